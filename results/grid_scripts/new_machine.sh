#!/bin/bash
# new_machine.sh: rebuild the grids' run folders after a machine replacement, from the repository alone.
# Finished jobs (a landed result.json) are copied back so the grids skip them; unfinished ones resume from the
# checkpoint carried on the branch tad-runs-carry (carry.sh) where there is one, else restart from step 0.
# Run from /work/main after `make venv`; then `bash ~/tad-runs/resume.sh <minutes the session has left>`.
set -e
M=/work/main; R=/work/tad-runs
cd $M
[ -d ../grid-fb2 ] || git worktree add ../grid-fb2 6e452ee
[ -d ../ladder21 ] || git worktree add ../ladder21 1df0b3f
[ -d ../grid-vw ] || git worktree add --detach ../grid-vw 6edd727  # Vel and the Walker pairs
mkdir -p $R/grid-fwdback/a/jobs $R/grid-fwdback/b/jobs $R/grid-cheetah/jobs $R/grid-vel/jobs $R/grid-walker-wp/jobs \
  $R/grid-walker-sw/jobs
[ -e $HOME/tad-runs ] || ln -s $R $HOME/tad-runs
for f in results/grid_scripts/*.sh results/grid_scripts/queue.txt; do  # a new file: a running slot keeps its own
  cp $f $R/.new && mv $R/.new $R/$(basename $f)
done
copy_finished() {  # copy_finished <landed jobs folder> <grid>: each finished job to the folder job.sh runs it in
  for j in $1/*; do
    [ -f $j/result.json ] || continue
    n=$(basename $j); dest=$(dirname $(bash $R/job.sh --dir $2 ${n%_s*} ${n##*_s}))  # <algo>_s<seed>
    [ -e $dest/$n ] && continue
    cp -r $j $dest/ && echo "finished job $n -> $dest"
  done
}
copy_finished results/hc_fwd_back_300k/jobs fwdback
copy_finished results/cheetah_speed_500k/jobs cheetah
for d in hc_vel_300k:vel walker_walk_prostrate_300k:walker_wp walker_stand_walk_300k:walker_sw; do
  [ -d results/${d%:*}/jobs ] && copy_finished results/${d%:*}/jobs ${d#*:}
done
bash $R/carry.sh restore || echo "new_machine: the carried jobs were not restored (above)"
