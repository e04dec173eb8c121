#!/bin/bash
# new_machine.sh: rebuild the grids' run folders after a machine replacement, from the repository alone.
# Finished jobs (a landed result.json) are copied back so the grids skip them; unfinished ones restart from step 0.
# Run from /work/main after `make venv`; then `bash ~/tad-runs/resume.sh`.
set -e
M=/work/main; R=/work/tad-runs
cd $M
[ -d ../grid-fb2 ] || git worktree add ../grid-fb2 6e452ee
[ -d ../ladder21 ] || git worktree add ../ladder21 1df0b3f
mkdir -p $R/grid-fwdback/a/jobs $R/grid-fwdback/b/jobs $R/grid-cheetah/jobs
[ -e $HOME/tad-runs ] || ln -s $R $HOME/tad-runs
cp results/grid_scripts/*.sh $R/
copy_finished() {  # copy_finished <landed jobs folder> <run folder for a job name> (a function of the name)
  for j in $1/*; do
    [ -f $j/result.json ] || continue
    n=$(basename $j); dest=$($2 $n)/jobs
    [ -e $dest/$n ] && continue
    cp -r $j $dest/ && echo "finished job $n -> $dest"
  done
}
fwdback_half() { case $1 in tad_s*|dreamer_s*) echo $R/grid-fwdback/a ;; *) echo $R/grid-fwdback/b ;; esac; }
cheetah() { echo $R/grid-cheetah; }
copy_finished results/hc_fwd_back_300k/jobs fwdback_half
copy_finished results/cheetah_speed_500k/jobs cheetah
