# PlaNet: Dreamer's world model, no actor or critic, CEM planning in the model (class sb3_tad.planet.PlaNet).
# rl_zoo3 hyperparameters for every id of the tad_envs suite.
#   python -m sb3_tad.experiments.zoo train --algo planet --env TadCheetahSpeed-v0 --seed 0
# The world model is trained as in dreamer.yml (same sizes, batches, schedule); imagination_* are unused.
# Planning: the CPU preset below (`planner_kwargs`); paper-scale is PlaNet's horizon 12, 10 iterations,
# 1000 candidates, top 100 (the class default). Exploration: the class default, Gaussian noise of std 0.3
# on the planned action (PlaNet's); `noise_type`/`noise_std` (rl_zoo3's keys) replace it.
# Budgets: dreamer.yml's short ones; where the results grids give the actors 3e5-5e5 steps, PlaNet keeps its
# CPU budget (a grid without -n trains each algorithm for its own). Planning costs far more per env step than an
# actor; the budgets are sized so that a run with the harness's evaluations ends within about two hours on the
# 2-core CPU they were measured on (README "CPU speed", `python -m benchmarks.planet_predict`; a slower CPU takes
# twice as long or more).
# `.dmc` / `.mujoco` are YAML anchors (rl_zoo3 reads only env-id keys): each id merges one
# with `<<:` and overrides what differs. State observations; for pixels add
# `--env-kwargs obs_type:"'pixels'"` (DMC ids); the encoder follows the observation space.

.dmc: &dmc  # 500 agent steps per episode (1000 control steps, action repeat 2)
  policy: MultiInputPolicy
  learning_starts: 2500          # 5 seed episodes (dreamer-pytorch: 5); -n must exceed it (TAD.learn warns)
  buffer_size: 300000            # paper-scale: 1e6
  batch_size: 16                 # sequences per update, split over tasks; paper-scale: 50
  seq_len: 32                    # paper-scale: 50
  train_freq: 5                  # one update per 5 env steps; paper-scale: 100 updates per episode (1 per 5 steps at 500 steps)
  gradient_steps: 1
  learning_rate: !!float 6e-4    # world model; dreamer-pytorch: 1e-3
  policy_kwargs: "dict(deter_size=128, stoch_size=32, hidden_size=128)"  # paper-scale: 200, 30, 200
  planner_kwargs:                # CPU preset; paper-scale: horizon 12, iterations 10, candidates 1000, top_k 100
    horizon: 12
    iterations: 5
    candidates: 300
    top_k: 30
  env_wrapper:                   # the eval env of rl_zoo3 must show the reward too (TAD wraps only its own env)
    - tad_envs.wrappers.RewardObservationWrapper:
        include_action: false

.mujoco: &mujoco  # 200 steps per episode, action repeat 1
  policy: MultiInputPolicy
  learning_starts: 1000          # 5 seed episodes; -n must exceed it (TAD.learn warns)
  buffer_size: 300000            # paper-scale: 1e6
  batch_size: 16                 # sequences per update, split over tasks; paper-scale: 50
  seq_len: 32                    # paper-scale: 50
  train_freq: 5                  # one update per 5 env steps
  gradient_steps: 1
  learning_rate: !!float 6e-4    # world model; dreamer-pytorch: 1e-3
  policy_kwargs: "dict(deter_size=100, stoch_size=30, hidden_size=100)"  # the authors' MuJoCo sizes (100, 30, 100)
  planner_kwargs:                # CPU preset; paper-scale: horizon 12, iterations 10, candidates 1000, top_k 100
    horizon: 12
    iterations: 5
    candidates: 300
    top_k: 30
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
  n_timesteps: !!float 3e4  # paper-scale: 1e7 (the paper's table)
TadHumanoidDirec2D-v0:
  <<: *mujoco
  n_timesteps: !!float 6e4  # paper-scale: 1e6 (the paper's table)
