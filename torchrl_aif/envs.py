"""A TorchRL model-based env over the learned world model (imagined rollouts, thesis Algorithm 1)."""

from __future__ import annotations

import torch as th
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, TensorSpec, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.model_based import ModelBasedEnvBase

from torchrl_aif._utils import check_world_model_specs, leaf_spec
from torchrl_aif.world_model import EnsembleWorldModel


def _strip_batch(spec: Composite, batch_size: th.Size) -> Composite:
    """The spec of one env of a batched env (its leading ``batch_size`` dims indexed away)."""
    for _ in batch_size:
        spec = spec[0]
    return spec


class AIFModelEnv(ModelBasedEnvBase):
    """Model-based env whose steps are draws from an :class:`EnsembleWorldModel`.

    The specs are taken from a real env (or given): the observation entry at the world model's
    ``observation_key`` (made Unbounded, same shape and dtype: a learned model's draws can leave the real
    bounds), the action entry at its ``action_key``, the reward and done specs. The world model
    is checked against them at construction (observation shape, bounded continuous action of the right size
    and with the world model's bounds). A step writes the sampled next observation, the model's mean reward
    under the env's reward key and all-False done flags (the model predicts no termination).

    Build it with ``batch_size=torch.Size([])`` (the default): the env is not batch-locked, so planners can
    step it with any expanded batch of candidates. :meth:`reset` keeps an observation found in the given
    tensordict (to imagine from real states) and otherwise draws one from the observation spec.

    Args:
        world_model (EnsembleWorldModel): the learned model.
        env (EnvBase, optional): a real env whose specs are copied (one env's specs if it is batched).
        observation_spec, action_spec, reward_spec, done_spec (TensorSpec, optional): specs to use instead
            of (or without) ``env``'s; a non-Composite observation or action spec is put under the world
            model's key.
        device (torch.device, optional): device of the env. Defaults to ``"cpu"``.
        batch_size (torch.Size, optional): batch size of the env. Defaults to ``torch.Size([])``.

    Examples:
        >>> import torch
        >>> from torchrl.envs import GymEnv
        >>> from torchrl.envs.utils import check_env_specs
        >>> from aif_core import GaussianEnsemble, RewardModel
        >>> from torchrl_aif import AIFModelEnv, EnsembleWorldModel
        >>> real = GymEnv("Pendulum-v1")
        >>> world_model = EnsembleWorldModel(
        ...     GaussianEnsemble(3, 1, ensemble_size=2, hidden_sizes=(16,)),
        ...     RewardModel(3, 1, hidden_sizes=(16,)),
        ...     action_spec=real.action_spec,
        ... )
        >>> env = AIFModelEnv(world_model, real)
        >>> check_env_specs(env)
        >>> env.rollout(5)["next", "reward"].shape
        torch.Size([5, 1])
    """

    def __init__(
        self,
        world_model: EnsembleWorldModel,
        env: EnvBase | None = None,
        *,
        observation_spec: TensorSpec | None = None,
        action_spec: TensorSpec | None = None,
        reward_spec: TensorSpec | None = None,
        done_spec: TensorSpec | None = None,
        device: th.device | str = "cpu",
        batch_size: th.Size | None = None,
    ) -> None:
        if not isinstance(world_model, EnsembleWorldModel):
            raise TypeError(f"world_model must be an EnsembleWorldModel, got {type(world_model).__name__}")
        batch_size = th.Size([]) if batch_size is None else th.Size(batch_size)
        super().__init__(world_model, device=device, batch_size=batch_size)
        if env is not None:
            real_batch = env.batch_size
            if observation_spec is None:
                observation_spec = _strip_batch(env.full_observation_spec, real_batch)
            if action_spec is None:
                action_spec = _strip_batch(env.full_action_spec, real_batch)
            if reward_spec is None:
                reward_spec = _strip_batch(env.full_reward_spec, real_batch)
            if done_spec is None:
                done_spec = _strip_batch(env.full_done_spec, real_batch)
        if observation_spec is None or action_spec is None:
            raise ValueError("AIFModelEnv needs a real env or its observation_spec and action_spec")
        wm = world_model
        obs_key, action_key = wm.observation_key, wm.action_key
        check_world_model_specs(wm, observation_spec, action_spec, action_key)
        obs_leaf = leaf_spec(observation_spec, obs_key, "observation").clone()
        action_leaf = leaf_spec(action_spec, action_key, "action").clone()
        if reward_spec is None:
            reward_key = wm.reward_key[1:] if isinstance(wm.reward_key, tuple) else wm.reward_key
            reward_spec = Composite({reward_key: Unbounded((1,))})
        elif not isinstance(reward_spec, Composite):
            reward_spec = Composite(reward=reward_spec)
        if len(list(reward_spec.keys(True, True))) != 1:
            raise ValueError(
                f"the world model writes one reward; the reward spec has {list(reward_spec.keys(True, True))}"
            )
        for key, leaf in reward_spec.items(True, True):
            if tuple(leaf.shape) != (1,):
                raise ValueError(
                    f"reward spec {key!r} has shape {tuple(leaf.shape)}; the world model writes (1,)"
                )
        if done_spec is None:
            done_spec = Composite(
                done=Categorical(2, (1,), dtype=th.bool), terminated=Categorical(2, (1,), dtype=th.bool)
            )
        elif not isinstance(done_spec, Composite):
            done_spec = Composite(done=done_spec)

        def batched(spec: Composite) -> Composite:
            return (
                spec.expand(*batch_size, *spec.shape).to(self.device) if batch_size else spec.to(self.device)
            )

        # A learned model's draws are not bounded by construction, so the observation spec is Unbounded (same
        # shape and dtype); resets without a given observation still draw from the real spec.
        self._reset_spec = batched(Composite({obs_key: obs_leaf}))
        unbounded = Unbounded(obs_leaf.shape, dtype=obs_leaf.dtype, device=obs_leaf.device)
        self.full_observation_spec = batched(Composite({obs_key: unbounded}))
        self.full_action_spec = batched(Composite({action_key: action_leaf}))
        self.full_reward_spec = batched(reward_spec.clone())
        self.full_done_spec = batched(done_spec.clone())
        self._env_reward_key = list(self.full_reward_spec.keys(True, True))[0]
        # Trailing shapes of the done flags, to build them without spec calls on every step.
        self._done_shapes = {
            key: self.full_done_spec[key].shape[len(batch_size) :]
            for key in self.full_done_spec.keys(True, True)
        }

    def _dones(self, shape: th.Size) -> dict:
        return {
            key: th.zeros(*shape, *tail, dtype=th.bool, device=self.device)
            for key, tail in self._done_shapes.items()
        }

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        obs_key = self.world_model.observation_key
        shape = tensordict.batch_size if tensordict is not None else self.batch_size
        observation = tensordict.get(obs_key, None) if tensordict is not None else None
        if observation is None:
            leading = shape[: len(shape) - len(self.batch_size)]
            observation = self._reset_spec[obs_key].rand(leading)
        return TensorDict({obs_key: observation, **self._dones(shape)}, batch_size=shape, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        wm = self.world_model
        out = wm(tensordict.select(*wm.in_keys))
        return TensorDict(
            {
                wm.observation_key: out.get(wm.next_observation_key),
                self._env_reward_key: out.get(wm.reward_key),
                **self._dones(tensordict.batch_size),
            },
            batch_size=tensordict.batch_size,
            device=self.device,
        )

    def _set_seed(self, seed: int | None) -> None:
        # Imagined draws use torch's global generator: seed it with torch.manual_seed.
        return None
