#!/bin/bash
# land.sh fwdback|cheetah|vel|walker_wp|walker_sw: the report (--report-only --no-figures) over the live run folders, copied into results/.
# Landed finished jobs missing from the live folders are reported from their landed copy.
set -e
shopt -s nullglob  # an empty jobs folder (a first landing) loops over nothing
M=/work/main; PY=$M/.venv/bin/python; R=$HOME/tad-runs
case $1 in
  fwdback) dest=$M/results/hc_fwd_back_300k; env=TadHalfCheetahFwdBack-v0; live="$R/grid-fwdback/a/jobs $R/grid-fwdback/b/jobs"
           args="--algos tad tad_sc dreamer sac recurrentppo_r -n 300000" ;;
  cheetah) dest=$M/results/cheetah_speed_500k; env=TadCheetahSpeed-v0; live="$R/grid-cheetah/jobs"
           args="--algos tad tad_sc dreamer sac sac_r planet" ;;
  vel)     dest=$M/results/hc_vel_300k; env=TadHalfCheetahVel-v0; live="$R/grid-vel/jobs"
           args="--algos tad tad_param dreamer recurrentppo_r" ;;
  walker_wp) dest=$M/results/walker_walk_prostrate_300k; env=TadWalkerWalkProstrate-v0; live="$R/grid-walker-wp/jobs"
           args="--algos tad dreamer sac" ;;
  walker_sw) dest=$M/results/walker_stand_walk_300k; env=TadWalkerStandWalk-v0; live="$R/grid-walker-sw/jobs"
           args="--algos tad dreamer sac" ;;
  *) echo "usage: land.sh fwdback|cheetah|vel|walker_wp|walker_sw"; exit 2 ;;
esac
tmp=$R/land-$1; rm -rf $tmp; mkdir -p $tmp/jobs $dest/jobs
for d in $live; do for j in $d/*; do [ -d $j ] && ln -s $j $tmp/jobs/; done; done
for j in $dest/jobs/*; do n=$(basename $j); [ -e $tmp/jobs/$n ] || { [ -f $j/result.json ] && cp -r $j $tmp/jobs/; }; done
cd $M
MUJOCO_GL=egl $PY -m sb3_tad.experiments.grid --env $env $args --seeds 0 1 2 --out $tmp --report-only --no-figures \
  --eval-freq 10000 --eval-episodes 1 --final-episodes 5 --max-workers 1 --threads 1 > $tmp/report.log 2>&1
cp $tmp/results.md $tmp/results.json $tmp/learning_curves.png $dest/
for j in $tmp/jobs/*; do
  n=$(basename $j); o=$dest/jobs/$n; mkdir -p $o
  cp $j/curve.jsonl $o/
  [ -f $j/result.json ] && cp $j/result.json $o/
  if [ -f $j/zoo/0.monitor.csv ]; then cp $j/zoo/0.monitor.csv $o/; elif [ -f $j/0.monitor.csv ]; then cp $j/0.monitor.csv $o/; fi
  if [ -f $j/zoo/$env/config.yml ]; then cp $j/zoo/$env/config.yml $o/; elif [ -f $j/config.yml ]; then cp $j/config.yml $o/; fi
done
echo landed $1 into $dest
