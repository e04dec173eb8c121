# RecurrentPPO w/ r: an RL2-style Pi3 baseline (LSTM over observation, previous action and reward).
# rl_zoo3 hyperparameters for every id of the tad_envs suite.
#   python -m sb3_tad.experiments.zoo train --algo recurrentppo_r --env TadCheetahSpeed-v0 --seed 0
# Budgets and sizes are chosen for a 2-core CPU; `# paper-scale:` notes the larger value.
# `.dmc` / `.mujoco` are YAML anchors (rl_zoo3 reads only env-id keys): each id merges one
# with `<<:` and overrides what differs. State observations; for pixels add
# `--env-kwargs obs_type:"'pixels'"` (DMC ids).

.dmc: &dmc  # 500 agent steps per episode (1000 control steps, action repeat 2)
  policy: MultiInputLstmPolicy
  n_envs: 4
  n_steps: 500                   # one episode per env per rollout
  batch_size: 250
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  normalize: true                # VecNormalize obs + reward (the evaluation reuses its obs statistics)
  policy_kwargs: "dict(net_arch=dict(pi=[128], vf=[128]), lstm_hidden_size=128, enable_critic_lstm=True)"  # sb3-contrib default: 256
  env_wrapper:
    - tad_envs.wrappers.RewardObservationWrapper:
        include_action: true

.mujoco: &mujoco  # 200 steps per episode, action repeat 1
  policy: MultiInputLstmPolicy
  n_envs: 4
  n_steps: 400                   # two episodes per env per rollout
  batch_size: 200
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  normalize: true                # VecNormalize obs + reward (the evaluation reuses its obs statistics)
  policy_kwargs: "dict(net_arch=dict(pi=[128], vf=[128]), lstm_hidden_size=128, enable_critic_lstm=True)"  # sb3-contrib default: 256
  env_wrapper:
    - tad_envs.wrappers.RewardObservationWrapper:
        include_action: true

TadCheetahSpeed-v0:
  <<: *dmc
  n_timesteps: !!float 2e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadCheetahSpeedB015-v0:
  <<: *dmc
  n_timesteps: !!float 2e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadCheetahSpeedB01-v0:
  <<: *dmc
  n_timesteps: !!float 2e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadCheetahSpeedSparse5-v0:
  <<: *dmc
  n_timesteps: !!float 2e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadCheetahSpeedSparse10-v0:
  <<: *dmc
  n_timesteps: !!float 2e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadPendulumAngle-v0:
  <<: *dmc
  n_timesteps: !!float 1e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadWalkerSpeed-v0:
  <<: *dmc
  n_timesteps: !!float 2e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadCartpoleBalanceMix-v0:
  <<: *dmc
  n_timesteps: !!float 1e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadWalkerMix-v0:
  <<: *dmc
  n_timesteps: !!float 2e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadCheetahMix-v0:
  <<: *dmc
  n_timesteps: !!float 2e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadWalkerStandWalk-v0:
  <<: *dmc
  n_timesteps: !!float 2e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadWalkerWalkProstrate-v0:
  <<: *dmc
  n_timesteps: !!float 2e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadCheetahRunMass-v0:
  <<: *dmc
  n_timesteps: !!float 2e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadWalkerWalkMass-v0:
  <<: *dmc
  n_timesteps: !!float 2e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadAcrobotCartpolePendulum-v0:
  <<: *dmc
  n_timesteps: !!float 4e5  # paper-scale: 1e6 (Dreamer's DMC budget)
TadWalkerCheetahHopper-v0:
  <<: *dmc
  n_timesteps: !!float 4e5  # paper-scale: 1e6 (Dreamer's DMC budget)

TadHalfCheetahFwdBack-v0:
  <<: *mujoco
  n_timesteps: !!float 3e5  # the results grid's budget; paper-scale: 1e7 (the paper's table)
TadHalfCheetahVel-v0:
  <<: *mujoco
  n_timesteps: !!float 3e5  # the results grid's budget; paper-scale: 1e7 (the paper's table)
TadHumanoidDirec2D-v0:
  <<: *mujoco
  n_timesteps: !!float 4e5  # paper-scale: 1e6 (the paper's table)
