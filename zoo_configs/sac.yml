# SAC: Markovian (Pi1 without reward), observation only.
# rl_zoo3 hyperparameters for every id of the tad_envs suite.
#   python -m sb3_tad.experiments.zoo train --algo sac --env TadCheetahSpeed-v0 --seed 0
# Budgets and sizes are chosen for a 2-core CPU; `# paper-scale:` notes the larger value.
# `.dmc` / `.mujoco` are YAML anchors (rl_zoo3 reads only env-id keys): each id merges one
# with `<<:` and overrides what differs. State observations; for pixels add
# `--env-kwargs obs_type:"'pixels'"` (DMC ids).

.dmc: &dmc  # 500 agent steps per episode (1000 control steps, action repeat 2)
  policy: MlpPolicy
  learning_starts: 2500          # 5 random episodes (Dreamer's seed episodes)
  buffer_size: 300000            # paper-scale: 1e6
  batch_size: 256
  learning_rate: !!float 3e-4
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[256, 256])"  # SAC+AE / CURL use 1024-wide layers

.mujoco: &mujoco  # 200 steps per episode, action repeat 1
  policy: MlpPolicy
  learning_starts: 1000          # 5 random episodes
  buffer_size: 300000            # paper-scale: 1e6
  batch_size: 256
  learning_rate: !!float 3e-4
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[256, 256])"

TadCheetahSpeed-v0:
  <<: *dmc
  n_timesteps: !!float 5e5  # the results grid's budget; paper-scale: 1e6 (Dreamer's DMC budget)
TadCheetahSpeedB015-v0:
  <<: *dmc
  n_timesteps: !!float 1e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadCheetahSpeedB01-v0:
  <<: *dmc
  n_timesteps: !!float 1e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadCheetahSpeedSparse5-v0:
  <<: *dmc
  n_timesteps: !!float 1e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadCheetahSpeedSparse10-v0:
  <<: *dmc
  n_timesteps: !!float 1e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadPendulumAngle-v0:
  <<: *dmc
  n_timesteps: !!float 5e4  # paper-scale: 1e6 (Dreamer's DMC budget)
TadWalkerSpeed-v0:
  <<: *dmc
  n_timesteps: !!float 1e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadCartpoleBalanceMix-v0:
  <<: *dmc
  n_timesteps: !!float 5e4  # paper-scale: 1e6 (Dreamer's DMC budget)
TadWalkerMix-v0:
  <<: *dmc
  n_timesteps: !!float 1e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadCheetahMix-v0:
  <<: *dmc
  n_timesteps: !!float 1e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadWalkerStandWalk-v0:
  <<: *dmc
  n_timesteps: !!float 3e5  # the results grid's budget; paper-scale: 1e6 (Dreamer's DMC budget)
TadWalkerWalkProstrate-v0:
  <<: *dmc
  n_timesteps: !!float 3e5  # the results grid's budget; paper-scale: 1e6 (Dreamer's DMC budget)
TadCheetahRunMass-v0:
  <<: *dmc
  n_timesteps: !!float 1e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadWalkerWalkMass-v0:
  <<: *dmc
  n_timesteps: !!float 1e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadAcrobotCartpolePendulum-v0:
  <<: *dmc
  n_timesteps: !!float 2e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadWalkerCheetahHopper-v0:
  <<: *dmc
  n_timesteps: !!float 2e5  # paper-scale: 1e6 (Dreamer's DMC budget)

TadHalfCheetahFwdBack-v0:
  <<: *mujoco
  n_timesteps: !!float 3e5  # the results grid's budget; paper-scale: 1e7 (the paper's table)
TadHalfCheetahVel-v0:
  <<: *mujoco
  n_timesteps: !!float 1e5  # paper-scale: 1e7 (the paper's table)
TadHumanoidDirec2D-v0:
  <<: *mujoco
  n_timesteps: !!float 2e5  # paper-scale: 1e6 (the paper's table)
