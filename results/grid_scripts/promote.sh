#!/bin/bash
# promote.sh fwdback|cheetah: offer every finished live job (result.json + its final model) to trained/.
M=/work/main; PY=$M/.venv/bin/python; R=$HOME/tad-runs
case $1 in
  fwdback) env=TadHalfCheetahFwdBack-v0; commit=6e452ee; src="issue-15 Fwd-Back grid, 300k env steps"; dirs="$R/grid-fwdback/a $R/grid-fwdback/b" ;;
  cheetah) env=TadCheetahSpeed-v0; commit=1df0b3f; src="issue-15 Cheetah_speed grid, YAML budget"; dirs="$R/grid-cheetah" ;;
  *) echo "usage: promote.sh fwdback|cheetah"; exit 2 ;;
esac
cd $M
for d in $dirs; do for j in $d/jobs/*; do
  [ -f $j/result.json ] && [ -f $j/zoo/$env.zip ] || continue
  n=$(basename $j); algo=${n%_s*}; seed=${n##*_s}
  if [ $1 = fwdback ]; then
    half=$(basename $d); algos=$([ $half = a ] && echo "tad dreamer" || echo "$algo")
    cmd="SB3_TAD_COMPILE=1 MUJOCO_GL=egl OMP_NUM_THREADS=1 python -m sb3_tad.experiments.grid --env $env --algos $algos --seeds 0 1 2 -n 300000 --out \$HOME/tad-runs/grid-fwdback/$half --eval-freq 10000 --eval-episodes 1 --final-episodes 5 --max-workers 1 --threads 1  # job $algo, seed $seed"
  else
    cmd="SB3_TAD_COMPILE=1 MUJOCO_GL=egl OMP_NUM_THREADS=1 python -m sb3_tad.experiments.grid --env $env --algos $algo --seeds 0 1 2 --out \$HOME/tad-runs/grid-cheetah --eval-freq 10000 --eval-episodes 1 --final-episodes 5 --max-workers 1 --threads 1  # job $algo, seed $seed"
  fi
  MUJOCO_GL=egl OMP_NUM_THREADS=1 $PY -m sb3_tad.experiments.trained promote $j --algo $algo --env $env --commit $commit \
    --command "$cmd" --source "$src" --note "trained from a clean worktree of $commit, one torch thread, beside one other job on 2 cores${NOTE:+; $NOTE}" 2>&1 | grep -v -i warn
done; done
