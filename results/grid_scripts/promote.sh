#!/bin/bash
# promote.sh <grid> (a name of grids.txt): offer every finished live job (result.json + its final model)
# to trained/, with the command job.sh ran it with.
M=/work/main; PY=$M/.venv/bin/python; R=$HOME/tad-runs
. "$(dirname "${BASH_SOURCE[0]}")/grids.sh"
[ $# = 1 ] || { echo "usage: promote.sh $(grid_names | tr ' ' '|')"; exit 2; }
grid "$1" || exit 2
src="issue-15 $label"; dirs=""; for f in $folders; do dirs+=" $R/$f"; done
cd $M
for d in $dirs; do for j in $d/jobs/*; do
  [ -f $j/result.json ] && [ -f $j/zoo/$env.zip ] || continue
  n=$(basename $j); algo=${n%_s*}; seed=${n##*_s}
  # the command of the job's grid as it ran (before session 21, a grid ran its three seeds in one command)
  out=\$HOME/tad-runs/${d#$R/}
  cmd="SB3_TAD_COMPILE=1 MUJOCO_GL=egl OMP_NUM_THREADS=1 python -m sb3_tad.experiments.grid --env $env --algos $algo --seeds $seed${budget:+ $budget} --out $out --eval-freq 10000 --eval-episodes 1 --final-episodes 5 --max-workers 1 --threads 1"
  MUJOCO_GL=egl OMP_NUM_THREADS=1 $PY -m sb3_tad.experiments.trained promote $j --algo $algo --env $env --commit $commit \
    --command "$cmd" --source "$src" --note "trained from a clean worktree of $commit, one torch thread, beside one other job on 2 cores${NOTE:+; $NOTE}" 2>&1 | grep -v -i warn
done; done
