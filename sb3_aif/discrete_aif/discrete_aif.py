"""DiscreteAIF: discrete active inference with Dirichlet learning (thesis ch. 4) as an SB3 algorithm."""

from __future__ import annotations

from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.utils import safe_mean

from aif_core.discrete import STRATEGIES
from sb3_aif.common.construction import check_policy_kwargs, resolve_policy_and_env
from sb3_aif.discrete_aif.policies import DiscreteAIFPolicy, Discretizer

SelfDiscreteAIF = TypeVar("SelfDiscreteAIF", bound="DiscreteAIF")

#: The policy's arguments, all constructor arguments of DiscreteAIF (through policy_kwargs they would clash).
_POLICY_ARGUMENTS = (
    "n_observations",
    "discretizer",
    "strategy",
    "instrumental_weight",
    "planner",
    "policy_len",
    "horizon",
    "discount",
    "sweeps",
    "tolerance",
    "novelty_scale",
    "precision",
    "n_states",
    "likelihood",
    "prior_concentration",
    "random_prior",
    "log_preferences",
)


def check_discrete_spaces(
    observation_space: spaces.Space, action_space: spaces.Space, algorithm: str
) -> None:
    """Raise ``ValueError`` unless actions are Discrete and observations Discrete (without a discretizer)."""
    supported = "Discrete actions with Discrete observations (or any observations with discretizer=...)"
    if not isinstance(action_space, spaces.Discrete):
        raise ValueError(f"{algorithm} supports {supported}; got the action space {action_space}")
    if not isinstance(observation_space, spaces.Discrete):
        raise ValueError(
            f"{algorithm} supports {supported}; got the observation space {observation_space} without a "
            "discretizer"
        )


class DiscreteAIF(BaseAlgorithm):
    """Discrete active inference (Tschantz 2022, ch. 4): categorical beliefs, Dirichlet learning of the
    transitions, actions from softmax(-G) with G the expected free energy of eq. 4.11-4.14.

    Each step: infer the state (eq. 4.7-4.8), learn the transition just made (eq. 4.9, rate ``learning_rate``
    = xi), score every action by novelty and instrumental value over the whole horizon (the recursion of
    :mod:`aif_core.recursive_efe`, continued from the previous step's plan) or over the enumerated
    policies of ``policy_len`` steps, act. There are no gradient
    steps: learning is the Dirichlet update. ``DiscreteAIF("MlpPolicy", env)`` and ``DiscreteAIF(env)``
    both work. :func:`aif_core.discrete.prune` reduces a learned model (eq. 4.18).

    :param policy: "MlpPolicy" (the one policy) or a policy class; an env or env id here is ``Cls(env)``.
    :param env: the environment, or its id; Discrete actions, Discrete observations unless ``discretizer``.
    :param strategy: "efe" (default), "instrumental", "epistemic" or "random" (§4.3.6).
    :param learning_rate: Dirichlet learning rate xi (thesis 0.001 with random priors near 1; 1.0 counts
        transitions).
    :param instrumental_weight: delta, the weight of instrumental value (eq. 4.14; thesis 1/10).
    :param planner: "recursive" (default): -G of each action over the whole horizon by the backward
        recursion of sophisticated inference (:func:`aif_core.recursive_efe.recursive_efe`), replanned
        after every step from the previous values; "enumerate": every action sequence of ``policy_len``
        steps, the thesis' ch. 4 setting; None: "enumerate" when ``policy_len`` is given, else "recursive".
    :param policy_len: length of the enumerated action sequences (1, the default, is the thesis' one-step
        look-ahead); "enumerate" only.
    :param horizon: "recursive": None plans without end (discounted, continuing from the previous plan);
        an int H plans exactly H steps afresh after every step.
    :param discount: "recursive": weight of each further step (< 1 when ``horizon`` is None).
    :param sweeps: "recursive" with ``horizon=None``: at most this many backups per env step.
    :param tolerance: the backups of a step stop once no state value moves by more than this.
    :param novelty_scale: factor on novelty's weight; None: 0.1 / (S - 1) when "recursive" (a
        transition's novelty (S - 1) / alpha_0 becomes 0.1 / alpha_0), 1 when "enumerate".
    :param precision: inverse temperature of phi_u = softmax(-G) (eq. 4.10), math.inf for the argmax;
        None: inf when "recursive", 1 when "enumerate".
    :param n_states: hidden states; None: one per observation with the identity likelihood.
    :param likelihood: known P(o | s) as an (O, S) array, None (identity) or "learn" (Dirichlet).
    :param prior_concentration: initial concentration of every Dirichlet entry; None: 0.1 / S when
        "recursive" (a tenth of a pseudo-count per column), 1 when "enumerate".
    :param random_prior: initial concentrations uniform in (0, prior_concentration), as in the thesis.
    :param log_preferences: rho = ln P(o) over observations, or None to learn it as the mean reward on
        arriving at each observation ("enumerate") or of each (state, action) ("recursive"); instrumental
        value is then the expected reward.
    :param absorbing_terminals: on termination (not truncation) also learn that the terminal observation is
        absorbing under every action, as in an MDP, so that its transitions are not forever novel (without
        it, unvisitable exits from goals and holes keep an epistemic value that attracts the agent).
    :param discretizer: ``fn(observation) -> int`` for non-Discrete observations (with ``n_observations``).
    :param n_observations: number of discrete observations when a discretizer is given.
    :param stats_window_size: episodes averaged in the rollout logs.
    :param tensorboard_log: tensorboard log folder, or None.
    :param policy_kwargs: further policy arguments (none today; the model's are this class' arguments).
    :param verbose: 0 silent, 1 info.
    :param seed: seed of Python, NumPy and torch (action draws use torch's generator).
    :param device: only "cpu" / "auto" are meaningful; the tensors are tiny.
    :param _init_setup_model: build the policy at construction (SB3 convention).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": DiscreteAIFPolicy}
    policy: DiscreteAIFPolicy

    def __init__(
        self,
        policy: str | type[DiscreteAIFPolicy] | GymEnv = "MlpPolicy",
        env: GymEnv | str | None = None,
        strategy: str = "efe",
        learning_rate: float = 1.0,
        instrumental_weight: float = 1.0,
        planner: str | None = None,
        policy_len: int | None = None,
        horizon: int | None = None,
        discount: float = 0.99,
        sweeps: int = 8,
        tolerance: float = 1e-6,
        novelty_scale: float | None = None,
        precision: float | None = None,
        n_states: int | None = None,
        likelihood: np.ndarray | str | None = None,
        prior_concentration: float | None = None,
        random_prior: bool = False,
        log_preferences: np.ndarray | None = None,
        absorbing_terminals: bool = True,
        discretizer: Discretizer | None = None,
        n_observations: int | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "cpu",
        _init_setup_model: bool = True,
    ) -> None:
        given = locals()
        if strategy not in STRATEGIES:
            raise ValueError(f"unknown strategy {strategy!r}; choose one of {', '.join(STRATEGIES)}")
        if discretizer is not None and n_observations is None:
            raise ValueError("a discretizer needs n_observations, the number of indices it returns")

        def check(obs_space: spaces.Space, act_space: spaces.Space, name: str) -> None:
            check_discrete_spaces(spaces.Discrete(1) if discretizer else obs_space, act_space, name)

        policy, env = resolve_policy_and_env(
            type(self).__name__, self.policy_aliases, policy, env, verbose, _init_setup_model, check
        )
        check_policy_kwargs(type(self).__name__, policy_kwargs, _POLICY_ARGUMENTS)
        super().__init__(
            policy,
            env,
            learning_rate,
            policy_kwargs=dict(policy_kwargs or {}),
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=True,
            seed=seed,
            supported_action_spaces=(spaces.Discrete,),
        )
        for name in _POLICY_ARGUMENTS:
            setattr(self, name, given[name])
        self.absorbing_terminals = absorbing_terminals
        self._beliefs: th.Tensor | None = None
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        args = {name: getattr(self, name) for name in _POLICY_ARGUMENTS}
        if self.discretizer is None:
            args["n_observations"] = int(self.observation_space.n)
        self.policy = self.policy_class(
            self.observation_space, self.action_space, **args, **self.policy_kwargs
        ).to(self.device)

    def _excluded_save_params(self) -> list[str]:
        # Beliefs belong to the current episodes, not to the model.
        return [*super()._excluded_save_params(), "_beliefs"]

    def learn(
        self: SelfDiscreteAIF,
        total_timesteps: int,
        callback: Any = None,
        log_interval: int = 1,
        tb_log_name: str = "DiscreteAIF",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfDiscreteAIF:
        """Act and learn for ``total_timesteps`` env steps (summed over envs).

        :param total_timesteps: env steps.
        :param callback: SB3 callback(s), called after every step; returning False stops learning.
        :param log_interval: episodes between log dumps.
        :param tb_log_name: tensorboard run name.
        :param reset_num_timesteps: restart the step counter (and the episodes).
        :param progress_bar: show a tqdm/rich progress bar.
        """
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        callback.on_training_start(locals(), globals())
        assert self.env is not None
        policy, lr = self.policy, float(self.lr_schedule(1.0))
        obs = policy.observation_index(self._last_obs)
        if self._beliefs is None or reset_num_timesteps:
            self._beliefs = policy.infer(obs, None, None)
        callback.on_rollout_start()
        while self.num_timesteps < total_timesteps:
            with th.no_grad():
                actions = policy.act(self._beliefs, deterministic=False)
            new_obs, rewards, dones, infos = self.env.step(actions.numpy())
            self.num_timesteps += self.env.num_envs
            callback.update_locals(locals())
            if not callback.on_step():
                break
            self._update_info_buffer(infos, dones)
            # The transition into a terminal observation counts; the reset observation starts afresh.
            arrived = [
                info["terminal_observation"] if done and "terminal_observation" in info else o
                for o, done, info in zip(new_obs, dones, infos)
            ]
            with th.no_grad():
                arrived_idx = policy.observation_index(arrived)
                belief = policy.infer(arrived_idx, self._beliefs, actions)
                reward = th.as_tensor(rewards, dtype=th.float64)
                policy.learn_step(
                    belief, self._beliefs, actions, arrived_idx, reward, lr, th.ones_like(reward).bool()
                )
                if self.absorbing_terminals:
                    ended = [d and not i.get("TimeLimit.truncated", False) for d, i in zip(dones, infos)]
                    policy.learn_absorbing(belief, lr, th.as_tensor(ended, dtype=th.bool))
                if policy.recursive:
                    policy.plan()
                new_idx = policy.observation_index(new_obs)
                done = th.as_tensor(dones, dtype=th.bool)
                self._beliefs = th.where(done[:, None], policy.infer(new_idx, None, None), belief)
            self._last_obs = new_obs
            self._episode_num += int(dones.sum())
            if log_interval and dones.any() and self._episode_num % log_interval == 0:
                self.dump_logs()
        callback.on_rollout_end()
        callback.on_training_end()
        return self

    def dump_logs(self) -> None:
        """Write the rollout statistics and the model's size to the logger."""
        assert self.ep_info_buffer is not None
        if len(self.ep_info_buffer) > 0:
            self.logger.record("rollout/ep_rew_mean", safe_mean([e["r"] for e in self.ep_info_buffer]))
            self.logger.record("rollout/ep_len_mean", safe_mean([e["l"] for e in self.ep_info_buffer]))
        self.logger.record("time/episodes", self._episode_num, exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.record("train/transition_counts", float(self.policy.b.sum()))
        self.logger.dump(step=self.num_timesteps)
