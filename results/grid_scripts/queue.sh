#!/bin/bash
# queue.sh <slot> <end>: one slot of the issue-15 grids. Runs the jobs of queue.txt in its order, one at a time:
# the first one that is not finished, not claimed by the other slot, and whose estimated time left ends at least
# MARGIN seconds before <end> (seconds since the epoch: when this session, and likely its machine, ends). A job
# that cannot end in time is not started: on a machine replaced between sessions its run would be lost.
slot=$1; end=$2; R=$HOME/tad-runs; MARGIN=${MARGIN:-600}
log() { echo "[$(date +%H:%M:%S)] $slot: $*"; }
declare -A said  # the jobs this slot has said it will not start (said once)
while true; do
  picked=""
  while read -r hours grid algo seed _; do
    [[ -z $hours || $hours == \#* ]] && continue
    d=$($R/job.sh --dir $grid $algo $seed) || continue
    [ -f $d/result.json ] && continue
    # time left: the estimate times the part of the budget still to run (progress.json of a resumable job)
    left=$(python3 -c "
import json, sys
try: p = json.load(open('$d/progress.json')); done = min(p['timesteps'] / p['total'], 1.0)
except (OSError, ValueError, KeyError, ZeroDivisionError): done = 0.0
print(round($hours * 3600 * (1 - done)))")
    if (( $(date +%s) + left + MARGIN > end )); then
      [ -n "${said[$grid-$algo-$seed]}" ] || log "not starting $grid $algo s$seed: about $((left / 60)) min to run, the session ends at $(date -d @$end +%H:%M)"
      said[$grid-$algo-$seed]=1; continue
    fi
    mkdir -p $R/claims; mkdir $R/claims/$grid-$algo-$seed 2>/dev/null || continue
    picked=1; log "start $grid $algo s$seed (about $((left / 60)) min)"
    $R/job.sh $grid $algo $seed >> $R/$slot.log 2>&1; log "end $grid $algo s$seed, rc $?"
    break
  done < $R/queue.txt
  [ -z "$picked" ] && { log "nothing left that ends in time"; exit 0; }
done
