#!/bin/bash
# Cheetah_speed grid, algorithms given as arguments, from the worktree of 1df0b3f; YAML budgets.
cd /work/ladder21 || exit 1
export SB3_TAD_COMPILE=1 MUJOCO_GL=egl OMP_NUM_THREADS=1
exec /work/main/.venv/bin/python -m sb3_tad.experiments.grid --env TadCheetahSpeed-v0 --algos "$@" --seeds 0 1 2 \
  --out $HOME/tad-runs/grid-cheetah --eval-freq 10000 --eval-episodes 1 --final-episodes 5 --max-workers 1 --threads 1
