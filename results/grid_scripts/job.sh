#!/bin/bash
# job.sh <grid> <algo> <seed>: one job of an issue-15 grid (one algorithm, one seed), from its grid's clean worktree,
# one torch thread; the grid command skips a finished job and resumes an unfinished one from its checkpoint.
# Grids: fwdback (commit 6e452ee, -n 300000, run folder halves a/b as before), cheetah (1df0b3f, YAML budgets),
# vel, walker_wp, walker_sw (6edd727, YAML budgets).
# job.sh --dir <grid> <algo> <seed> prints the job's folder instead (queue.sh reads its result and progress there).
dir_only=""; [ "$1" = --dir ] && { dir_only=1; shift; }
grid=$1; algo=$2; seed=$3; R=$HOME/tad-runs
n=""
case $grid in
  fwdback)   wt=/work/grid-fb2;  env=TadHalfCheetahFwdBack-v0; n="-n 300000"
             case $algo in tad|dreamer) out=$R/grid-fwdback/a ;; *) out=$R/grid-fwdback/b ;; esac ;;
  cheetah)   wt=/work/ladder21;  env=TadCheetahSpeed-v0;        out=$R/grid-cheetah ;;
  vel)       wt=/work/grid-vw;   env=TadHalfCheetahVel-v0;      out=$R/grid-vel ;;
  walker_wp) wt=/work/grid-vw;   env=TadWalkerWalkProstrate-v0; out=$R/grid-walker-wp ;;
  walker_sw) wt=/work/grid-vw;   env=TadWalkerStandWalk-v0;     out=$R/grid-walker-sw ;;
  *) echo "job.sh: unknown grid '$grid' (fwdback cheetah vel walker_wp walker_sw)"; exit 2 ;;
esac
[ -n "$dir_only" ] && { echo $out/jobs/${algo}_s$seed; exit 0; }
cd $wt || exit 1
export SB3_TAD_COMPILE=1 MUJOCO_GL=egl OMP_NUM_THREADS=1
exec /work/main/.venv/bin/python -m sb3_tad.experiments.grid --env $env --algos $algo --seeds $seed $n \
  --out $out --eval-freq 10000 --eval-episodes 1 --final-episodes 5 --max-workers 1 --threads 1
