#!/bin/bash
# Fwd-Back half b, one algorithm: grid_fbx.sh b <algo>
half=$1; algo=$2
cd /work/grid-fb2 || exit 1
export SB3_TAD_COMPILE=1 MUJOCO_GL=egl OMP_NUM_THREADS=1
exec /work/main/.venv/bin/python -m sb3_tad.experiments.grid --env TadHalfCheetahFwdBack-v0 --algos $algo --seeds 0 1 2 \
  -n 300000 --out $HOME/tad-runs/grid-fwdback/$half --eval-freq 10000 --eval-episodes 1 --final-episodes 5 --max-workers 1 --threads 1
