# CHI in the RL Baselines3 Zoo's format: the benchmarks' cpu profile (benchmarks/suites/profiles.py; a test keeps
# the two equal). SAC's own arguments keep SB3's defaults unless listed.
# python -m sb3_aif.zoo.train --algo chi --env sb3_aif/PointMassWall-v0

# Any other env: the class defaults.
default:
  n_timesteps: 10000
  policy: MlpPolicy

sb3_aif/PointMassWall-v0:
  n_timesteps: 10000  # 100 episodes of 100 decisions; the goal moves after 50 (thesis Fig. 6.9C)
  policy: MlpPolicy
  env_kwargs:
    episode_steps: 100
    action_repeat: 1
    goal_change_episode: 50
  ensemble_size: 5
  horizon: 15
  n_candidates: 200
  n_iterations: 4
  relative_beta: true
  model_batch_size: 64
  n_epochs: 100
  holdout_ratio: 0.1
  patience: 5
  cold_start: false
  reward_next_state: true
  propagation: mean
  n_particles: 5
  policy_kwargs: "dict(net_arch=[64, 64], model_net_arch=[64, 64], reward_net_arch=[64, 64])"

sb3_aif/HalfCheetahRun-v0:
  n_timesteps: 5000  # 100 episodes of 50 decisions
  policy: MlpPolicy
  env_kwargs:
    episode_steps: 100
    action_repeat: 2
  learning_starts: 250
  ensemble_size: 5
  horizon: 15
  n_candidates: 200
  n_iterations: 4
  relative_beta: true
  model_batch_size: 64
  n_epochs: 100
  holdout_ratio: 0.1
  patience: 5
  cold_start: false
  reward_next_state: true
  propagation: mean
  n_particles: 5
  policy_kwargs: "dict(net_arch=[64, 64], model_net_arch=[64, 64], reward_net_arch=[64, 64])"
