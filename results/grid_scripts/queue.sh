#!/bin/bash
# queue.sh <slot> <end>: one slot of the issue-15 grids. Runs the jobs of queue.txt in its order, one at a time:
# the first one that is not finished, not claimed by the other slot, and whose estimated time left ends at least
# MARGIN seconds before <end> (seconds since the epoch: when this session, and likely its machine, ends). A job
# already under way (one with a progress.json) goes before any fresh one, one that ends in time first, so that a
# job longer than a session resumes the next and results land and the carry (carry.sh) stays at two jobs. When no
# job can end in time beside another but one can alone (its estimate times ALONE), and the other slot runs nothing,
# the slot runs that one alone and the other waits for it: on a fresh machine that is the one way a job longer than
# a session beside another still ends. Only when none can, the slot starts the first unfinished one anyway rather
# than stand idle: its checkpoints resume it next session on this machine (or, after a session cut off mid-way,
# carried on a new one).
slot=$1; end=$2; R=$HOME/tad-runs; MARGIN=${MARGIN:-600}
# a job's time alone over its time beside another job (Walker TAD-CE's 10k intervals, results/README.md)
ALONE=${ALONE:-0.82}; POLL=${POLL:-30}  # POLL: seconds between looks while the other slot runs alone
log() { echo "[$(date +%H:%M:%S)] $slot: $*"; }
declare -A said  # the jobs this slot has said it will not start in time (said once)
# pick <in_time> [started] [alone]: start the first job of queue.txt that is free (with in_time=1, one that ends
# before <end>; with started=1, one already under way; with alone=1, one that ends in time alone, if the other slot
# runs nothing) and run it to its end; returns 1 if no job was started, 0 once one has run or while the other slot
# runs one alone (the loop below then waits for it).
pick() {
  local in_time=$1 started=${2:-0} alone=${3:-0} hours grid algo seed d left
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
print(round($hours * 3600 * (1 - done) * ($ALONE if $alone else 1)))")
    if (( in_time && $(date +%s) + left + MARGIN > end )); then
      (( started || alone )) || [ -n "${said[$grid-$algo-$seed]}" ] || log "not starting $grid $algo s$seed in time: about $((left / 60)) min to run, the session ends at $(date -d @$end +%H:%M)"
      said[$grid-$algo-$seed]=1; continue
    fi
    # claim under a lock, so that a slot never starts a job while the other takes the machine alone
    mkdir -p $R/claims; exec 9>$R/claims/.lock; flock 9
    if [ -e $R/claims/solo ]; then flock -u 9; return 0; fi
    if (( alone )) && compgen -G "$R/claims/running-*" >/dev/null; then flock -u 9; return 1; fi
    mkdir $R/claims/$grid-$algo-$seed 2>/dev/null || { flock -u 9; continue; }
    touch $R/claims/running-$slot; (( alone )) && echo "$slot $grid $algo s$seed" > $R/claims/solo
    flock -u 9
    if (( alone )); then log "start $grid $algo s$seed alone (about $((left / 60)) min; the other slot waits)"
    elif (( in_time )); then log "start $grid $algo s$seed (about $((left / 60)) min)"
    else log "start $grid $algo s$seed (about $((left / 60)) min, past the session's end: its checkpoints resume it next session)"; fi
    $R/job.sh $grid $algo $seed >> $R/$slot.log 2>&1; log "end $grid $algo s$seed, rc $?"
    rm -f $R/claims/running-$slot; (( alone )) && rm -f $R/claims/solo
    return 0
  done < $R/queue.txt
  return 1
}
while :; do
  if [ -e $R/claims/solo ]; then
    log "waiting: $(cat $R/claims/solo 2>/dev/null) runs alone"
    while [ -e $R/claims/solo ]; do sleep $POLL; done
  fi
  pick 1 1 || pick 0 1 || pick 1 || pick 1 0 1 || pick 0 || break
done
log "nothing left to run"
