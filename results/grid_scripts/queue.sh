#!/bin/bash
# queue.sh <slot> <end>: one slot of the issue-15 grids. Runs the jobs of queue.txt in its order, one at a time:
# the first one that is not finished, not claimed by the other slot, and whose estimated time left ends at least
# MARGIN seconds before <end> (seconds since the epoch: when this session, and likely its machine, ends). A job
# already under way (one with a progress.json) goes before any fresh one, one that ends in time first, so that a
# job longer than a session resumes the next and results land and the carry (carry.sh) stays at two jobs. When no
# job can end in time, the slot starts the first unfinished one anyway rather than stand idle: its checkpoints
# resume it next session on this machine (or, after a session cut off mid-way, carried on a new one).
slot=$1; end=$2; R=$HOME/tad-runs; MARGIN=${MARGIN:-600}
log() { echo "[$(date +%H:%M:%S)] $slot: $*"; }
declare -A said  # the jobs this slot has said it will not start in time (said once)
# pick <in_time> [started]: start the first job of queue.txt that is free (with in_time=1, one that ends before <end>;
# with started=1, one already under way) and run it to its end; returns 1 if no job was started.
pick() {
  local in_time=$1 started=${2:-0} hours grid algo seed d left
  while read -r hours grid algo seed _; do
    [[ -z $hours || $hours == \#* ]] && continue
    d=$($R/job.sh --dir $grid $algo $seed) || continue
    [ -f $d/result.json ] && continue
    (( started )) && [ ! -f $d/progress.json ] && continue
    # time left: the estimate times the part of the budget still to run (progress.json of a resumable job)
    left=$(python3 -c "
import json, sys
try: p = json.load(open('$d/progress.json')); done = min(p['timesteps'] / p['total'], 1.0)
except (OSError, ValueError, KeyError, ZeroDivisionError): done = 0.0
print(round($hours * 3600 * (1 - done)))")
    if (( in_time && $(date +%s) + left + MARGIN > end )); then
      (( started )) || [ -n "${said[$grid-$algo-$seed]}" ] || log "not starting $grid $algo s$seed in time: about $((left / 60)) min to run, the session ends at $(date -d @$end +%H:%M)"
      said[$grid-$algo-$seed]=1; continue
    fi
    mkdir -p $R/claims; mkdir $R/claims/$grid-$algo-$seed 2>/dev/null || continue
    if (( in_time )); then log "start $grid $algo s$seed (about $((left / 60)) min)"
    else log "start $grid $algo s$seed (about $((left / 60)) min, past the session's end: its checkpoints resume it next session)"; fi
    $R/job.sh $grid $algo $seed >> $R/$slot.log 2>&1; log "end $grid $algo s$seed, rc $?"
    return 0
  done < $R/queue.txt
  return 1
}
while pick 1 1 || pick 0 1 || pick 1 || pick 0; do :; done
log "nothing left to run"
