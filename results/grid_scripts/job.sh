#!/bin/bash
# job.sh <grid> <algo> <seed>: one job of an issue-15 grid (one algorithm, one seed), from its grid's clean worktree,
# one torch thread; the grid command skips a finished job and resumes an unfinished one from its checkpoint.
# The grids, their worktrees, commits and run folders: grids.txt.
# job.sh --dir <grid> <algo> <seed> prints the job's folder instead (queue.sh reads its result and progress there).
dir_only=""; [ "$1" = --dir ] && { dir_only=1; shift; }
algo=$2; seed=$3; R=$HOME/tad-runs
. "$(dirname "${BASH_SOURCE[0]}")/grids.sh"
grid "$1" || exit 2
set -- $folders; out=$R/$1  # two run folders: the first for tad and dreamer (Fwd-Back's halves)
if [ $# -gt 1 ]; then case $algo in tad|dreamer) ;; *) out=$R/$2 ;; esac; fi
[ -n "$dir_only" ] && { echo $out/jobs/${algo}_s$seed; exit 0; }
cd $wt || exit 1
export SB3_TAD_COMPILE=1 MUJOCO_GL=egl OMP_NUM_THREADS=1
exec /work/main/.venv/bin/python -m sb3_tad.experiments.grid --env $env --algos $algo --seeds $seed $budget \
  --out $out --eval-freq 10000 --eval-episodes 1 --final-episodes 5 --max-workers 1 --threads 1
