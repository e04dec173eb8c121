#!/bin/bash
# new_machine.sh: rebuild the grids' run folders after a machine replacement, from the repository alone.
# Finished jobs (a landed result.json) are copied back so the grids skip them; unfinished ones resume from the
# checkpoint carried on the branch tad-runs-carry (carry.sh) where there is one, else restart from step 0.
# Run from /work/main after `make venv`; then `bash ~/tad-runs/resume.sh <minutes the session has left>`.
set -e
M=/work/main; R=/work/tad-runs
cd $M
. results/grid_scripts/grids.sh
for name in $(grid_names); do  # the worktrees the grids run from, and their run folders
  grid $name
  [ -d $wt ] || git worktree add --detach $wt $commit
  for f in $folders; do mkdir -p $R/$f/jobs; done
done
[ -e $HOME/tad-runs ] || ln -s $R $HOME/tad-runs
for f in results/grid_scripts/*.sh results/grid_scripts/*.txt; do  # a new file: a running slot keeps its own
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
for name in $(grid_names); do grid $name; [ -d results/$results/jobs ] && copy_finished results/$results/jobs $name; done
bash $R/carry.sh restore || echo "new_machine: the carried jobs were not restored (above)"
