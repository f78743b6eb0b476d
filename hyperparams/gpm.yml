# GPM (Zhang et al., ICLR 2022) on SAC, the SRL paper's main-text comparison:
#   python -m rl_zoo3.train --algo gpm --env Pendulum-v1
# sb3_srl.GPM with the authors' Pendulum configuration (gpm_pendulum.gin): plans of 3 actions, 100-unit
# networks, learning rate 5e-4, batch 64, a target commitment of 1.5 steps; the budgets and learning_starts of
# hyperparams/sac.yml. The authors give no other task's setting with L = 3, so every task takes it.

default: &default
  policy: MlpPolicy
  n_timesteps: !!float 1e6
  learning_rate: !!float 5e-4
  buffer_size: 1000000
  batch_size: 64
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  learning_starts: 10000
  plan_length: 3
  target_commitment: 1.5
  policy_kwargs: "dict(net_arch=dict(pi=[100, 100], qf=[100, 100]), gru_hidden_size=100)"

Pendulum-v1:
  <<: *default
  n_timesteps: !!float 3e4
  learning_starts: 1000

InvertedPendulum-v5:
  <<: *default

InvertedDoublePendulum-v5:
  <<: *default

Hopper-v5:
  <<: *default

Walker2d-v5:
  <<: *default
