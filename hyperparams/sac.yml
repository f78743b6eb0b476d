# SB3 SAC with the same shared settings as hyperparams/srl.yml (the drop-in comparison):
#   python -m rl_zoo3.train --algo sac --env ENV -conf hyperparams/sac.yml
# Budgets, learning_starts and the other shared settings are those of srl.yml (tests/test_zoo.py checks
# that the two files agree); FASEvalCallback evaluates SAC by repeating its action k times at ASL k.
# SAC-J (trained with each action repeated J times, i.e. frame-skip) is hyperparams/sac_j.yml.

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
  # No FASEvalCallback here: FAS needs per-env constants, known only for the paper's tasks. For another
  # env, add one with its constants, e.g. callback: [{sb3_srl.FASEvalCallback: {eval_freq: 50000,
  # n_eval_episodes: 10, offset: 0.0, max_reward: 500.0}}] (costs: see the entries below).
  # SAC trains several times faster than SRL-16 per step, so its FAS evaluations below are half as
  # frequent as in srl.yml, to stay under about a tenth of its training time.

# 30k steps (about 300 s of training): 6 evaluations x 3 s (6%)
Pendulum-v1:
  <<: *default
  n_timesteps: !!float 3e4
  learning_starts: 1000
  callback:
    - sb3_srl.FASEvalCallback:
        eval_freq: 5000
        n_eval_episodes: 5

# 500k steps (about 5,000 s): 10 evaluations x <= 56 s
LunarLanderContinuous-v3:
  <<: *default
  n_timesteps: !!float 5e5
  callback: &fas_500k
    - sb3_srl.FASEvalCallback:
        eval_freq: 50000
        n_eval_episodes: 10

# 500k steps; 50-step episodes: 10 evaluations x about 3 s
Reacher-v5:
  <<: *default
  n_timesteps: !!float 5e5
  callback: *fas_500k

# 1M steps (about 10,000 s): 10 evaluations x <= 56 s (< 6%)
Hopper-v5:
  <<: *default
  callback: &fas_1m
    - sb3_srl.FASEvalCallback:
        eval_freq: 100000
        n_eval_episodes: 10

Walker2d-v5:
  <<: *default
  callback: *fas_1m

InvertedPendulum-v5:
  <<: *default
  callback: *fas_1m

InvertedDoublePendulum-v5:
  <<: *default
  callback: *fas_1m

Swimmer-v5:
  <<: *default
  callback: *fas_1m

# 5M steps: 20 evaluations x <= 56 s (< 3%). The paper's 27-d Ant observation.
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
