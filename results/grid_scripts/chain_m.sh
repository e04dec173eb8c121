#!/bin/bash
# Two slots, one job each at a time (session 18, new machine).
R=$HOME/tad-runs
( $R/grid_fb.sh a >> $R/slot1.log 2>&1; $R/grid_fbx.sh b tad_sc >> $R/slot1.log 2>&1; $R/grid_cs.sh tad tad_sc dreamer >> $R/slot1.log 2>&1 ) &
( $R/grid_fbx.sh b recurrentppo_r >> $R/slot2.log 2>&1; $R/grid_fbx.sh b sac >> $R/slot2.log 2>&1; $R/grid_cs.sh sac sac_r >> $R/slot2.log 2>&1 ) &
wait
