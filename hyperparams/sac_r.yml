# SAC-R (randomized frame-skipping, the paper's appendix A.12): SB3 SAC whose every action is held for a number of
# primitive steps drawn uniformly from 1..J per decision, J = 16, through sb3_srl.baselines.RandomFrameSkip;
# otherwise hyperparams/sac.yml. Evaluated like SAC-J (FAS repeats its action k times).
#   python -m rl_zoo3.train --algo sac --env ENV -conf hyperparams/sac_r.yml
# SB3 counts one VecEnv step per decision here, and a decision averages (J + 1) / 2 = 8.5 primitive steps: so
# n_timesteps, learning_starts and eval_freq are the primitive-step values of sac.yml divided by 8.5 (about the
# same primitive budget; benchmarks/reproduce.py --algos sacr counts the primitive steps exactly).

default:
  policy: MlpPolicy
  n_timesteps: 117647.0
  learning_rate: 0.0003
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  learning_starts: 1176
  policy_kwargs: dict(net_arch=[256, 256])
  vec_env_wrapper:
  - sb3_srl.baselines.RandomFrameSkip:
      max_steps: 16
Pendulum-v1:
  policy: MlpPolicy
  n_timesteps: 3529.0
  learning_rate: 0.0003
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  learning_starts: 118
  policy_kwargs: dict(net_arch=[256, 256])
  vec_env_wrapper:
  - sb3_srl.baselines.RandomFrameSkip:
      max_steps: 16
Hopper-v5:
  policy: MlpPolicy
  n_timesteps: 117647.0
  learning_rate: 0.0003
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  learning_starts: 1176
  policy_kwargs: dict(net_arch=[256, 256])
  vec_env_wrapper:
  - sb3_srl.baselines.RandomFrameSkip:
      max_steps: 16
