#!/bin/bash
# resume.sh <minutes this session has left> | none: start the two slots of queue.sh in the background.
# With minutes, a slot resumes a job under way first, then prefers fresh jobs that can end before then (a job that
# ends in the session lands its result in it), then one that can end in time alone (the other slot then waits), and
# starts another only when none can; with "none" every job is taken in order, the ones under way first.
R=$HOME/tad-runs
if pgrep -f "experiments.grid" >/dev/null; then echo "a grid is running; not starting"; exit 1; fi
case $1 in
  none) end=$(( $(date +%s) + 10 * 365 * 86400 )) ;;
  ''|*[!0-9]*) echo "usage: resume.sh <minutes this session has left> | none"; exit 2 ;;
  *) end=$(( $(date +%s) + $1 * 60 )) ;;
esac
rm -rf $R/claims  # no grid runs, so no job is held
for slot in slot1 slot2; do
  nohup bash $R/queue.sh $slot $end >> $R/queue_$slot.log 2>&1 &
  sleep 2  # the first slot claims first (claims are atomic either way)
done
echo "started; the slots end by $(date -d @$end '+%F %H:%M')"
# the carry of the unfinished jobs' checkpoints, every 30 minutes (carry.sh; it outlives a session cut off mid-way)
pgrep -f "carry.sh every" >/dev/null || { nohup bash $R/carry.sh every 30 >> $R/carry.log 2>&1 & }
