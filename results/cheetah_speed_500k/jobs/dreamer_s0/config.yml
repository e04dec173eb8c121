!!python/object/apply:collections.OrderedDict
- - - batch_size
    - 16
  - - behavior_kwargs
    - actor_lr: 0.0002
      critic_lr: 0.0003
      imagination_batch: 256
      imagination_horizon: 15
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
  - - n_timesteps
    - 500000.0
  - - policy
    - MultiInputPolicy
  - - policy_kwargs
    - dict(deter_size=128, stoch_size=32, hidden_size=128)
  - - reward_input
    - null
  - - seq_len
    - 32
  - - task_loss
    - null
  - - train_freq
    - 5
