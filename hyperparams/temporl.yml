# TempoRL (Biedenkapp et al., ICML 2021) on SAC, the paper's appendix A.13 baseline:
#   python -m rl_zoo3.train --algo temporl --env Pendulum-v1 -conf hyperparams/temporl.yml
# sb3_srl.TempoRL: SAC's settings of hyperparams/sac.yml plus max_skip, the longest repeat in primitive
# steps, the paper's per task (its table A.13), and the authors' epsilon-greedy repeat exploration of 0.1.

default: &default
  policy: MlpPolicy
  n_timesteps: !!float 1e6
  learning_rate: !!float 3e-4
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  learning_starts: 10000
  policy_kwargs: "dict(net_arch=[256, 256])"
  max_skip: 10
  skip_exploration: 0.1

Pendulum-v1:
  <<: *default
  n_timesteps: !!float 3e4
  learning_starts: 1000
  max_skip: 6

InvertedPendulum-v5:
  <<: *default
  max_skip: 10

Hopper-v5:
  <<: *default
  max_skip: 9

Walker2d-v5:
  <<: *default
  max_skip: 7

Ant-v5:
  <<: *default
  max_skip: 3

HalfCheetah-v5:
  <<: *default
  max_skip: 3

InvertedDoublePendulum-v5:
  <<: *default
  max_skip: 5
