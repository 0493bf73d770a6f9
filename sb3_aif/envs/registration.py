"""Registration of the task environments with gymnasium."""

from __future__ import annotations

import gymnasium as gym

#: Registered id -> factory entry point. Every factory takes ``episode_steps`` (raw steps per episode)
#: and ``action_repeat``; the specs set no ``max_episode_steps`` so that the factory alone owns the limit.
ENV_ENTRY_POINTS: dict[str, str] = {
    "sb3_aif/SparseMountainCar-v0": "sb3_aif.envs.mountain_car:make_sparse_mountain_car",
    "sb3_aif/HalfCheetahFlip-v0": "sb3_aif.envs.half_cheetah:make_half_cheetah_flip",
    "sb3_aif/HalfCheetahRun-v0": "sb3_aif.envs.half_cheetah:make_half_cheetah_run",
    "sb3_aif/PointMassWall-v0": "sb3_aif.envs.point_mass:make_point_mass_wall",
    "sb3_aif/Chemotaxis-v0": "sb3_aif.envs.chemotaxis:make_chemotaxis",
    "sb3_aif/InformationSampling-v0": "sb3_aif.envs.information_sampling:make_information_sampling",
}


def register_envs() -> None:
    """Register all ``sb3_aif/...`` environment ids; safe to call any number of times."""
    for env_id, entry_point in ENV_ENTRY_POINTS.items():
        # Re-registering an id makes gymnasium warn, so skip ids that are already known.
        if env_id not in gym.envs.registry:
            gym.register(id=env_id, entry_point=entry_point, max_episode_steps=None)
