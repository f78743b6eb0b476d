# SRL hyperparameters for RL Zoo: python -m rl_zoo3.train --algo srl --env ENV
# (found without -conf once sb3-srl is installed). The settings of the paper and of the authors' code
# (the project's SRL reference, section 5): hidden 256, lr 3e-4 everywhere, batch 256, buffer 1e6,
# gamma 0.99, tau 0.005, one update per primitive step, policy_delay 4, dynamics model 400-300.
# seq_len (J) per task is the one with the best published FAS (reference, section 8); change it with
# --hyperparams seq_len:8. The actor loss is the package's default, with the termination model (docs/experiments.md);
# --hyperparams termination_model:False gives the paper's.
#
# FASEvalCallback cost. One FAS evaluation is 16 ASLs x n_eval_episodes episodes. Measured with
# `python benchmarks/diagnostics/fas_eval_cost.py` (2-core CPU, 1 torch thread, SRL-16): a training step costs about
# 40 ms, an evaluated primitive step about 0.2-0.35 ms. So a 10-episode FAS evaluation costs about
# 16 x 10 x 200 x 0.2 ms = 6 s on Pendulum (200-step episodes) and at most 16 x 10 x 1000 x 0.35 ms = 56 s on
# a MuJoCo task (1000-step episodes), against 40 ms x budget for training. The periods below keep the FAS
# evaluations under about a tenth of the training time (each entry gives its estimate).
# The zoo's own EvalCallback (-eval-freq, --eval-episodes; the paper used 5,000 steps, 2,500 for Pendulum
# and LunarLander, 10 episodes) runs on top, at the training J.

default: &default
  policy: MlpSequencePolicy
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
  policy_kwargs: "dict(net_arch=dict(pi=[256], qf=[256, 256]), gru_hidden_size=256)"
  # No FASEvalCallback here: FAS needs per-env constants, known only for the paper's tasks. For another
  # env, add one with its constants, e.g. callback: [{sb3_srl.FASEvalCallback: {eval_freq: 50000,
  # n_eval_episodes: 10, offset: 0.0, max_reward: 500.0}}] (costs: see the entries below).

# 30k steps (1,200 s of training): 12 evaluations x 6 s = 72 s (6%)
Pendulum-v1:
  <<: *default
  n_timesteps: !!float 3e4
  learning_starts: 1000
  callback:
    - sb3_srl.FASEvalCallback:
        eval_freq: 2500
        n_eval_episodes: 10

# 500k steps (20,000 s): 20 evaluations x <= 56 s (< 6%)
LunarLanderContinuous-v3:
  <<: *default
  n_timesteps: !!float 5e5
  callback: &fas_500k
    - sb3_srl.FASEvalCallback:
        eval_freq: 25000
        n_eval_episodes: 10

# 500k steps; 50-step episodes: 20 evaluations x about 3 s
Reacher-v5:
  <<: *default
  n_timesteps: !!float 5e5
  callback: *fas_500k

# 1M steps (40,000 s): 20 evaluations x <= 56 s (< 3%)
Hopper-v5:
  <<: *default
  callback: &fas_1m
    - sb3_srl.FASEvalCallback:
        eval_freq: 50000
        n_eval_episodes: 10

Walker2d-v5:
  <<: *default
  seq_len: 8
  callback: *fas_1m

InvertedPendulum-v5:
  <<: *default
  callback: *fas_1m

InvertedDoublePendulum-v5:
  <<: *default
  seq_len: 4
  callback: *fas_1m

Swimmer-v5:
  <<: *default
  callback: *fas_1m

# 5M steps (200,000 s): 20 evaluations x <= 56 s (< 1%). The paper's 27-d Ant observation.
Ant-v5:
  <<: *default
  n_timesteps: !!float 5e6
  env_kwargs:
    include_cfrc_ext_in_observation: false
  callback:
    - sb3_srl.FASEvalCallback:
        eval_freq: 250000
        n_eval_episodes: 10
        env_kwargs:
          include_cfrc_ext_in_observation: false

HalfCheetah-v5:
  <<: *default
  n_timesteps: !!float 5e6
  callback:
    - sb3_srl.FASEvalCallback:
        eval_freq: 250000
        n_eval_episodes: 10

# 10M steps: 20 evaluations
Humanoid-v5:
  <<: *default
  n_timesteps: !!float 1e7
  callback:
    - sb3_srl.FASEvalCallback:
        eval_freq: 500000
        n_eval_episodes: 10
