#!/bin/bash
# Two slots, one job each at a time (one torch thread per job). Each grid command skips finished jobs and
# resumes the others from their checkpoints, so rerunning this after an interruption continues where it stopped.
R=$HOME/tad-runs
( $R/grid_fbx.sh b tad_sc >> $R/slot1.log 2>&1; $R/grid_cs.sh tad tad_sc dreamer >> $R/slot1.log 2>&1 ) &
( $R/grid_fbx.sh b sac >> $R/slot2.log 2>&1; $R/grid_fb.sh a >> $R/slot2.log 2>&1; $R/grid_cs.sh sac sac_r >> $R/slot2.log 2>&1 ) &
wait
