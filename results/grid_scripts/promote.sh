#!/bin/bash
# promote.sh fwdback|cheetah|vel|walker_wp|walker_sw: offer every finished live job (result.json + its final model)
# to trained/, with the command job.sh ran it with.
M=/work/main; PY=$M/.venv/bin/python; R=$HOME/tad-runs
case $1 in
  fwdback) env=TadHalfCheetahFwdBack-v0; commit=6e452ee; src="issue-15 Fwd-Back grid, 300k env steps"; dirs="$R/grid-fwdback/a $R/grid-fwdback/b" ;;
  cheetah) env=TadCheetahSpeed-v0; commit=1df0b3f; src="issue-15 Cheetah_speed grid, YAML budget"; dirs="$R/grid-cheetah" ;;
  vel) env=TadHalfCheetahVel-v0; commit=6edd727; src="issue-15 Vel grid, YAML budget"; dirs="$R/grid-vel" ;;
  walker_wp) env=TadWalkerWalkProstrate-v0; commit=6edd727; src="issue-15 walk&prostrate grid, YAML budget"; dirs="$R/grid-walker-wp" ;;
  walker_sw) env=TadWalkerStandWalk-v0; commit=6edd727; src="issue-15 stand&walk grid, YAML budget"; dirs="$R/grid-walker-sw" ;;
  *) echo "usage: promote.sh fwdback|cheetah|vel|walker_wp|walker_sw"; exit 2 ;;
esac
cd $M
for d in $dirs; do for j in $d/jobs/*; do
  [ -f $j/result.json ] && [ -f $j/zoo/$env.zip ] || continue
  n=$(basename $j); algo=${n%_s*}; seed=${n##*_s}
  # the command of the job's grid as it ran (before session 21, a grid ran its three seeds in one command)
  budget=$([ $1 = fwdback ] && echo " -n 300000"); out=\$HOME/tad-runs/${d#$R/}
  cmd="SB3_TAD_COMPILE=1 MUJOCO_GL=egl OMP_NUM_THREADS=1 python -m sb3_tad.experiments.grid --env $env --algos $algo --seeds $seed$budget --out $out --eval-freq 10000 --eval-episodes 1 --final-episodes 5 --max-workers 1 --threads 1"
  MUJOCO_GL=egl OMP_NUM_THREADS=1 $PY -m sb3_tad.experiments.trained promote $j --algo $algo --env $env --commit $commit \
    --command "$cmd" --source "$src" --note "trained from a clean worktree of $commit, one torch thread, beside one other job on 2 cores${NOTE:+; $NOTE}" 2>&1 | grep -v -i warn
done; done
