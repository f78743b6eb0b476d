# SAC-J: SB3 SAC whose every action is held for J = 4 primitive steps (frame-skip), through
# sb3_srl.SequenceVecWrapper in repeat mode; otherwise hyperparams/sac.yml.
#   python -m rl_zoo3.train --algo sac --env ENV -conf hyperparams/sac_j.yml
# SB3 counts one VecEnv step per decision here, so n_timesteps, learning_starts and eval_freq are the
# primitive-step values of sac.yml divided by J (the same primitive budget). For another J, change steps_per_decision
# and divide those by that J; tests/test_zoo.py checks this file against sac.yml.

default:
  policy: MlpPolicy
  n_timesteps: 250000.0
  learning_rate: 0.0003
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  learning_starts: 2500
  policy_kwargs: dict(net_arch=[256, 256])
  vec_env_wrapper:
  - sb3_srl.SequenceVecWrapper:
      steps_per_decision: 4
      mode: repeat
Pendulum-v1:
  policy: MlpPolicy
  n_timesteps: 7500.0
  learning_rate: 0.0003
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  learning_starts: 250
  policy_kwargs: dict(net_arch=[256, 256])
  callback:
  - sb3_srl.FASEvalCallback:
      eval_freq: 1250
      n_eval_episodes: 5
  vec_env_wrapper:
  - sb3_srl.SequenceVecWrapper:
      steps_per_decision: 4
      mode: repeat
LunarLanderContinuous-v3:
  policy: MlpPolicy
  n_timesteps: 125000.0
  learning_rate: 0.0003
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  learning_starts: 2500
  policy_kwargs: dict(net_arch=[256, 256])
  callback:
  - sb3_srl.FASEvalCallback:
      eval_freq: 12500
      n_eval_episodes: 10
  vec_env_wrapper:
  - sb3_srl.SequenceVecWrapper:
      steps_per_decision: 4
      mode: repeat
Reacher-v5:
  policy: MlpPolicy
  n_timesteps: 125000.0
  learning_rate: 0.0003
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  learning_starts: 2500
  policy_kwargs: dict(net_arch=[256, 256])
  callback:
  - sb3_srl.FASEvalCallback:
      eval_freq: 12500
      n_eval_episodes: 10
  vec_env_wrapper:
  - sb3_srl.SequenceVecWrapper:
      steps_per_decision: 4
      mode: repeat
Hopper-v5:
  policy: MlpPolicy
  n_timesteps: 250000.0
  learning_rate: 0.0003
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  learning_starts: 2500
  policy_kwargs: dict(net_arch=[256, 256])
  callback:
  - sb3_srl.FASEvalCallback:
      eval_freq: 25000
      n_eval_episodes: 10
  vec_env_wrapper:
  - sb3_srl.SequenceVecWrapper:
      steps_per_decision: 4
      mode: repeat
Walker2d-v5:
  policy: MlpPolicy
  n_timesteps: 250000.0
  learning_rate: 0.0003
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  learning_starts: 2500
  policy_kwargs: dict(net_arch=[256, 256])
  callback:
  - sb3_srl.FASEvalCallback:
      eval_freq: 25000
      n_eval_episodes: 10
  vec_env_wrapper:
  - sb3_srl.SequenceVecWrapper:
      steps_per_decision: 4
      mode: repeat
InvertedPendulum-v5:
  policy: MlpPolicy
  n_timesteps: 250000.0
  learning_rate: 0.0003
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  learning_starts: 2500
  policy_kwargs: dict(net_arch=[256, 256])
  callback:
  - sb3_srl.FASEvalCallback:
      eval_freq: 25000
      n_eval_episodes: 10
  vec_env_wrapper:
  - sb3_srl.SequenceVecWrapper:
      steps_per_decision: 4
      mode: repeat
InvertedDoublePendulum-v5:
  policy: MlpPolicy
  n_timesteps: 250000.0
  learning_rate: 0.0003
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  learning_starts: 2500
  policy_kwargs: dict(net_arch=[256, 256])
  callback:
  - sb3_srl.FASEvalCallback:
      eval_freq: 25000
      n_eval_episodes: 10
  vec_env_wrapper:
  - sb3_srl.SequenceVecWrapper:
      steps_per_decision: 4
      mode: repeat
Swimmer-v5:
  policy: MlpPolicy
  n_timesteps: 250000.0
  learning_rate: 0.0003
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  learning_starts: 2500
  policy_kwargs: dict(net_arch=[256, 256])
  callback:
  - sb3_srl.FASEvalCallback:
      eval_freq: 25000
      n_eval_episodes: 10
  vec_env_wrapper:
  - sb3_srl.SequenceVecWrapper:
      steps_per_decision: 4
      mode: repeat
Ant-v5:
  policy: MlpPolicy
  n_timesteps: 1250000.0
  learning_rate: 0.0003
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  learning_starts: 2500
  policy_kwargs: dict(net_arch=[256, 256])
  env_kwargs:
    include_cfrc_ext_in_observation: false
  callback:
  - sb3_srl.FASEvalCallback:
      eval_freq: 62500
      n_eval_episodes: 10
      env_kwargs:
        include_cfrc_ext_in_observation: false
  vec_env_wrapper:
  - sb3_srl.SequenceVecWrapper:
      steps_per_decision: 4
      mode: repeat
HalfCheetah-v5:
  policy: MlpPolicy
  n_timesteps: 1250000.0
  learning_rate: 0.0003
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  learning_starts: 2500
  policy_kwargs: dict(net_arch=[256, 256])
  callback:
  - sb3_srl.FASEvalCallback:
      eval_freq: 62500
      n_eval_episodes: 10
  vec_env_wrapper:
  - sb3_srl.SequenceVecWrapper:
      steps_per_decision: 4
      mode: repeat
Humanoid-v5:
  policy: MlpPolicy
  n_timesteps: 2500000.0
  learning_rate: 0.0003
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  learning_starts: 2500
  policy_kwargs: dict(net_arch=[256, 256])
  callback:
  - sb3_srl.FASEvalCallback:
      eval_freq: 125000
      n_eval_episodes: 10
  vec_env_wrapper:
  - sb3_srl.SequenceVecWrapper:
      steps_per_decision: 4
      mode: repeat
