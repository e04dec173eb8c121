# TAD-Continuous (zoo name tad_param): regress the task-parameter vector (info['task_vector']).
# rl_zoo3 hyperparameters for every id of the tad_envs suite.
#   python -m sb3_tad.experiments.zoo train --algo tad_param --env TadCheetahSpeed-v0 --seed 0
# Budgets and sizes are chosen for a 2-core CPU; `# paper-scale:` notes the larger value.
# `.dmc` / `.mujoco` are YAML anchors (rl_zoo3 reads only env-id keys): each id merges one
# with `<<:` and overrides what differs. State observations; for pixels add
# `--env-kwargs obs_type:"'pixels'"` (DMC ids); the encoder follows the observation space.

.dmc: &dmc  # 500 agent steps per episode (1000 control steps, action repeat 2)
  policy: MultiInputPolicy
  task_loss: param
  learning_starts: 2500          # 5 seed episodes (dreamer-pytorch: 5); -n must exceed it (TAD.learn warns)
  buffer_size: 300000            # paper-scale: 1e6
  batch_size: 16                 # sequences per update, split over tasks; paper-scale: 50
  seq_len: 32                    # paper-scale: 50
  train_freq: 5                  # one update per 5 env steps; paper-scale: 100 updates per episode (1 per 5 steps at 500 steps)
  gradient_steps: 1
  learning_rate: !!float 6e-4    # world model; dreamer-pytorch: 1e-3
  behavior_kwargs:               # sb3_tad.behavior.BehaviorConfig
    imagination_horizon: 15
    imagination_batch: 256       # paper-scale: every posterior state (50 x 50)
    actor_lr: !!float 2e-4       # the class default (returns are normalised); dreamer-pytorch: 8e-5
    critic_lr: !!float 3e-4      # the class default; dreamer-pytorch: 8e-5
  policy_kwargs: "dict(deter_size=128, stoch_size=32, hidden_size=128)"  # paper-scale: 200, 30, 200
  env_wrapper:                   # the eval env of rl_zoo3 must show the reward too (TAD wraps only its own env)
    - tad_envs.wrappers.RewardObservationWrapper:
        include_action: false

.mujoco: &mujoco  # 200 steps per episode, action repeat 1
  policy: MultiInputPolicy
  task_loss: param
  learning_starts: 1000          # 5 seed episodes; -n must exceed it (TAD.learn warns)
  buffer_size: 300000            # paper-scale: 1e6
  batch_size: 16                 # sequences per update, split over tasks; paper-scale: 50
  seq_len: 32                    # paper-scale: 50
  train_freq: 5                  # one update per 5 env steps
  gradient_steps: 1
  learning_rate: !!float 6e-4    # world model; dreamer-pytorch: 1e-3
  behavior_kwargs:               # sb3_tad.behavior.BehaviorConfig
    imagination_horizon: 15
    imagination_batch: 256       # paper-scale: every posterior state (50 x 50)
    actor_lr: !!float 2e-4       # the class default (returns are normalised); dreamer-pytorch: 8e-5
    critic_lr: !!float 3e-4      # the class default; dreamer-pytorch: 8e-5
  policy_kwargs: "dict(deter_size=100, stoch_size=30, hidden_size=100)"  # the authors' MuJoCo sizes (100, 30, 100)
  env_wrapper:                   # the eval env of rl_zoo3 must show the reward too (TAD wraps only its own env)
    - tad_envs.wrappers.RewardObservationWrapper:
        include_action: false

TadCheetahSpeed-v0:
  <<: *dmc
  n_timesteps: !!float 3e4  # paper-scale: 1e6 (Dreamer's DMC budget)
TadCheetahSpeedB015-v0:
  <<: *dmc
  n_timesteps: !!float 3e4  # paper-scale: 1e6 (Dreamer's DMC budget)
TadCheetahSpeedB01-v0:
  <<: *dmc
  n_timesteps: !!float 3e4  # paper-scale: 1e6 (Dreamer's DMC budget)
TadCheetahSpeedSparse5-v0:
  <<: *dmc
  n_timesteps: !!float 3e4  # paper-scale: 1e6 (Dreamer's DMC budget)
TadCheetahSpeedSparse10-v0:
  <<: *dmc
  n_timesteps: !!float 3e4  # paper-scale: 1e6 (Dreamer's DMC budget)
TadPendulumAngle-v0:
  <<: *dmc
  n_timesteps: !!float 2e4  # paper-scale: 1e6 (Dreamer's DMC budget)
TadWalkerSpeed-v0:
  <<: *dmc
  n_timesteps: !!float 3e4  # paper-scale: 1e6 (Dreamer's DMC budget)
TadCartpoleBalanceMix-v0:
  <<: *dmc
  n_timesteps: !!float 2e4  # paper-scale: 1e6 (Dreamer's DMC budget)
TadWalkerMix-v0:
  <<: *dmc
  n_timesteps: !!float 3e4  # paper-scale: 1e6 (Dreamer's DMC budget)
TadCheetahMix-v0:
  <<: *dmc
  n_timesteps: !!float 3e4  # paper-scale: 1e6 (Dreamer's DMC budget)
TadWalkerStandWalk-v0:
  <<: *dmc
  n_timesteps: !!float 3e4  # paper-scale: 1e6 (Dreamer's DMC budget)
TadWalkerWalkProstrate-v0:
  <<: *dmc
  n_timesteps: !!float 3e4  # paper-scale: 1e6 (Dreamer's DMC budget)
TadCheetahRunMass-v0:
  <<: *dmc
  n_timesteps: !!float 3e4  # paper-scale: 1e6 (Dreamer's DMC budget)
TadWalkerWalkMass-v0:
  <<: *dmc
  n_timesteps: !!float 3e4  # paper-scale: 1e6 (Dreamer's DMC budget)
TadAcrobotCartpolePendulum-v0:
  <<: *dmc
  n_timesteps: !!float 6e4  # paper-scale: 1e6 (Dreamer's DMC budget)
TadWalkerCheetahHopper-v0:
  <<: *dmc
  n_timesteps: !!float 6e4  # paper-scale: 1e6 (Dreamer's DMC budget)

TadHalfCheetahFwdBack-v0:
  <<: *mujoco
  n_timesteps: !!float 3e4  # paper-scale: 1e7 (the paper's table)
TadHalfCheetahVel-v0:
  <<: *mujoco
  n_timesteps: !!float 3e5  # the results grid's budget; paper-scale: 1e7 (the paper's table)
TadHumanoidDirec2D-v0:
  <<: *mujoco
  n_timesteps: !!float 6e4  # paper-scale: 1e6 (the paper's table)
