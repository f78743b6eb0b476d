# Latent SRL (the paper's appendix A.8) for RL Zoo:
#   python -m rl_zoo3.train --algo srl --env Walker2d-v5 -conf hyperparams/srl_latent.yml
# (found by name once sb3-srl is installed). SRL as in srl.yml, with the policy "LatentMlpSequencePolicy": an
# encoder (2 x 256 -> a 50-d latent, its EMA the consistency loss's target) whose latents the actor, the critics
# and the dynamics model work on, trained over 5-step windows of the replay buffer (docs/srl.md). J = 16, the
# sequence length of the paper's latent experiment.

default: &default
  policy: LatentMlpSequencePolicy
  n_timesteps: !!float 1e6
  learning_rate: !!float 3e-4
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  learning_starts: 10000
  seq_len: 16
  policy_delay: 4
  dynamics_learning_rate: !!float 3e-4
  dynamics_tau: 0.005
  policy_kwargs: "dict(latent_dim=50, encoder_net_arch=[256, 256], net_arch=dict(pi=[256], qf=[256, 256]), gru_hidden_size=256)"

Pendulum-v1:
  <<: *default
  n_timesteps: !!float 3e4
  learning_starts: 1000

# 1M steps: 20 FAS evaluations x <= 56 s (srl.yml has the estimate)
Hopper-v5:
  <<: *default
  callback: &fas_1m
    - sb3_srl.FASEvalCallback:
        eval_freq: 50000
        n_eval_episodes: 10

Walker2d-v5:
  <<: *default
  callback: *fas_1m
