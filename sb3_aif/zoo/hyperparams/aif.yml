# AIF in the RL Baselines3 Zoo's format: the benchmarks' cpu profile (benchmarks/suites/profiles.py; a test keeps
# the two equal). n_timesteps = the cpu profile's budget (episodes x decisions per episode).
# python -m sb3_aif.zoo.train --algo aif --env sb3_aif/SparseMountainCar-v0

# Any other env: the class defaults.
default:
  n_timesteps: 10000
  policy: MlpPolicy

sb3_aif/SparseMountainCar-v0:
  n_timesteps: 1000  # 10 episodes of 100 decisions
  policy: MlpPolicy
  env_kwargs:
    episode_steps: 300
    action_repeat: 3
  preferred_reward: 1.0  # the task's maximum reward (thesis §3.4.5)
  ensemble_size: 5
  horizon: 20
  n_candidates: 200
  top_k: 20
  n_iterations: 4
  ig_variance_floor: 0.3
  batch_size: 64
  n_epochs: 100
  holdout_ratio: 0.1
  patience: 5
  cold_start: false
  reward_next_state: true
  propagation: mean
  n_particles: 5
  terminal_value: true  # a learned value past the horizon: the goal lies beyond it (AIF's docs, Notes)
  policy_kwargs: "dict(net_arch=[64, 64], reward_net_arch=[64, 64])"

sb3_aif/HalfCheetahRun-v0: &half_cheetah
  n_timesteps: 5000  # 100 episodes of 50 decisions
  policy: MlpPolicy
  env_kwargs:
    episode_steps: 100
    action_repeat: 2
  info_weight: 0.1
  learning_starts: 250
  ensemble_size: 5
  horizon: 15
  n_candidates: 200
  top_k: 20
  n_iterations: 4
  ig_variance_floor: 0.3
  batch_size: 64
  n_epochs: 100
  holdout_ratio: 0.1
  patience: 5
  cold_start: false
  reward_next_state: true
  propagation: mean
  n_particles: 5
  policy_kwargs: "dict(net_arch=[64, 64], reward_net_arch=[64, 64])"

sb3_aif/HalfCheetahFlip-v0: *half_cheetah
