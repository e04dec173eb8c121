!!python/object/apply:collections.OrderedDict
- - - batch_size
    - 16
  - - buffer_size
    - 300000
  - - env_wrapper
    - - tad_envs.wrappers.RewardObservationWrapper:
          include_action: false
  - - gradient_steps
    - 1
  - - learning_rate
    - 0.0006
  - - learning_starts
    - 2500
  - - monitor_kwargs
    - override_existing: false
  - - n_timesteps
    - 30000.0
  - - planner_kwargs
    - candidates: 300
      horizon: 12
      iterations: 5
      top_k: 30
  - - policy
    - MultiInputPolicy
  - - policy_kwargs
    - dict(deter_size=128, stoch_size=32, hidden_size=128)
  - - seq_len
    - 32
  - - train_freq
    - 5
