"""Task environments of the thesis (sparse Mountain Car, Half-Cheetah run/flip, point mass with wall,
chemotaxis, the ch. 5 categorisation task).

The Half-Cheetah names import MuJoCo (the ``mujoco`` extra), so they load on first use only.
"""

from typing import Any

from sb3_aif.envs.chemotaxis import Chemotaxis, make_chemotaxis
from sb3_aif.envs.information_sampling import InformationSampling, make_information_sampling
from sb3_aif.envs.mountain_car import SparseMountainCar, make_sparse_mountain_car
from sb3_aif.envs.point_mass import PointMassWall, make_point_mass_wall
from sb3_aif.envs.registration import ENV_ENTRY_POINTS, register_envs
from sb3_aif.envs.wrappers import ActionRepeat

_MUJOCO_NAMES = ("HalfCheetahFlip", "make_half_cheetah_flip", "make_half_cheetah_run")


def __getattr__(name: str) -> Any:
    if name in _MUJOCO_NAMES:
        from sb3_aif.envs import half_cheetah

        return getattr(half_cheetah, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "ENV_ENTRY_POINTS",
    "ActionRepeat",
    "Chemotaxis",
    "HalfCheetahFlip",
    "InformationSampling",
    "PointMassWall",
    "SparseMountainCar",
    "make_chemotaxis",
    "make_half_cheetah_flip",
    "make_half_cheetah_run",
    "make_information_sampling",
    "make_point_mass_wall",
    "make_sparse_mountain_car",
    "register_envs",
]
