#!/bin/bash
# Fwd-Back half a (TAD-CE, Dreamer) from the worktree of 6e452ee.
cd /work/grid-fb2 || exit 1
export SB3_TAD_COMPILE=1 MUJOCO_GL=egl OMP_NUM_THREADS=1
exec /work/main/.venv/bin/python -m sb3_tad.experiments.grid --env TadHalfCheetahFwdBack-v0 --algos tad dreamer --seeds 0 1 2 \
  -n 300000 --out $HOME/tad-runs/grid-fwdback/a --eval-freq 10000 --eval-episodes 1 --final-episodes 5 --max-workers 1 --threads 1
