#!/bin/bash
# land.sh <grid> (a name of grids.txt): the report (--report-only --no-figures) over the live run folders, copied into results/.
# Landed finished jobs missing from the live folders are reported from their landed copy.
set -e
shopt -s nullglob  # an empty jobs folder (a first landing) loops over nothing
M=/work/main; PY=$M/.venv/bin/python; R=$HOME/tad-runs
. "$(dirname "${BASH_SOURCE[0]}")/grids.sh"
[ $# = 1 ] || { echo "usage: land.sh $(grid_names | tr ' ' '|')"; exit 2; }
grid "$1"
dest=$M/results/$results; live=""; for f in $folders; do live+=" $R/$f/jobs"; done
args="--algos $algos $budget"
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
