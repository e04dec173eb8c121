#!/bin/bash
# carry.sh save | restore | every <minutes> | show: carry the unfinished jobs' latest checkpoints from one machine
# to the next, on the branch tad-runs-carry of /work/main. Its one commit is replaced at each save (no history), so
# a clone fetches only the current carry. save: one <grid folder>+<job>.tar.xz per unfinished job with a checkpoint
# past step 0 (its checkpoint.json, the folder it points at, curve.jsonl, zoo/, progress.json at the checkpoint),
# taken beside running jobs (a checkpoint is complete once checkpoint.json points at it), and one per finished job
# whose result.json is not yet landed under results/ (result.json, curve.jsonl, zoo/ with the final model), so a
# job that ends after a session's stop is not lost with its machine. restore: unpacks each carried job whose live
# folder is missing, unfinished or behind it, before any grid runs (new_machine.sh calls it); the queue then
# resumes the unfinished ones from their checkpoints and skips the finished ones, for land.sh. The carry's commit is
# also checked out, detached, in the worktree $PIN, and held as a branch of a clone in $CLONE: a machine replacement
# can drop every branch but main and has kept the worktrees at their commits, but a session cut off mid-way kept
# neither, only the clones in /tmp with their refs (session 43). Restore takes the first it finds: the branch, the
# worktree, the clone, else the newest carry commit still in the repository's objects.
set -e
M=${CARRY_REPO:-/work/main}; R=$HOME/tad-runs; BRANCH=tad-runs-carry; PIN=${CARRY_PIN:-$(dirname $M)/tad-runs-carry}
CLONE=${CARRY_CLONE:-/tmp/tad-runs-carry-clone}; SUBJECT="carry of the unfinished grid jobs"
. "$(dirname "${BASH_SOURCE[0]}")/grids.sh"; GRIDS=$(grid_folders)  # the grids' run folders (grids.txt)
TMP=$(mktemp -d); trap 'rm -rf $TMP' EXIT  # one scratch folder per process, removed however it ends
field() { python3 -c "import json,sys; print(json.load(open(sys.argv[1]))[sys.argv[2]])" "$1" "$2"; }  # <json> <key>
steps() { field "$1" timesteps; }

pin() {  # pin <commit>: check it out in the worktree $PIN, made (again) where it is missing or broken
  if git -C $PIN rev-parse --is-inside-work-tree >/dev/null 2>&1 && [ "$(git -C $PIN rev-parse --show-toplevel)" = "$(cd $PIN && pwd -P)" ]; then
    git -C $PIN checkout -q --detach $1
  else
    rm -rf $PIN; git -C $M worktree prune; git -C $M worktree add -q --detach $PIN $1
  fi
}
unpin() { [ -e $PIN ] || return 0; git -C $M worktree remove --force $PIN 2>/dev/null || rm -rf $PIN; git -C $M worktree prune; }
keep_clone() {  # a fresh clone of $M in $CLONE, whose refs/remotes/origin/$BRANCH is the carry just saved
  rm -rf $CLONE.new
  if git clone -q $M $CLONE.new 2>/dev/null && [ "$(git -C $CLONE.new rev-parse -q --verify refs/remotes/origin/$BRANCH)" = "$1" ]; then
    rm -rf $CLONE; mv $CLONE.new $CLONE
  else
    rm -rf $CLONE.new; echo "carry: the clone $CLONE could not be made (the branch and the worktree hold the carry)"
  fi
}
carry_ref() {  # the carry's commit: the branch, the pinned worktree's, the clone's, the newest in the objects; else none
  local c
  if git -C $M rev-parse -q --verify $BRANCH >/dev/null; then git -C $M rev-parse $BRANCH; return; fi
  if git -C $PIN rev-parse -q --verify HEAD >/dev/null 2>&1; then
    case $(git -C $PIN log -1 --format=%s HEAD) in "$SUBJECT"*) git -C $PIN rev-parse HEAD; return ;; esac
  fi
  if c=$(git -C $CLONE rev-parse -q --verify refs/remotes/origin/$BRANCH 2>/dev/null); then
    git -C $M fetch -q $CLONE refs/remotes/origin/$BRANCH && { echo $c; return; }  # its objects, into $M
  fi
  git -C $M cat-file --batch-all-objects --batch-check='%(objecttype) %(objectname)' | awk '$1 == "commit" {print $2}' |
    git -C $M log --no-walk --stdin --format='%ct %H %s' 2>/dev/null | grep -F " $SUBJECT" | sort -n | tail -n 1 | cut -d' ' -f2
}

landed() {  # landed <grid folder> <job folder>: its result.json is already in results/ (land.sh's folder for the grid)
  local d; d=$(grid_results $1) || return 1
  cmp -s $2/result.json $M/results/$d/jobs/$(basename $2)/result.json
}

save() {
  local tmp=$TMP/save; rm -rf $tmp; mkdir $tmp
  local entries="" listing="" g j n folder try ok failed="" file
  for g in $GRIDS; do for j in $R/$g/jobs/*; do
    n=$(basename $j); file=${g//\//+}+$n.tar.xz
    if [ -f $j/result.json ]; then  # finished: carried (result, curve, final model) until land.sh has landed it
      landed $g $j && continue
      rm -rf $tmp/stage; mkdir -p $tmp/stage/$n
      cp -r $j/result.json $j/curve.jsonl $j/zoo $tmp/stage/$n/ ||
        { echo "carry: $g/$n: its finished run could not be taken"; failed=1; continue; }
      cp $j/checkpoint.json $j/progress.json $tmp/stage/$n/ 2>/dev/null || true
      tar -C $tmp/stage -cJf $tmp/$file $n
      entries+="100644 blob $(git -C $M hash-object -w $tmp/$file)"$'\t'"$file"$'\n'
      listing+="$g/$n finished, not landed, $(du -k $tmp/$file | cut -f1) KiB"$'\n'
      continue
    fi
    [ -f $j/checkpoint.json ] || continue
    ok=""
    for try in 1 2 3; do  # a new checkpoint may replace the pointed-at folder while it is copied: take it again
      rm -rf $tmp/stage; mkdir -p $tmp/stage/$n
      cp $j/checkpoint.json $tmp/stage/$n/
      folder=$(field $tmp/stage/$n/checkpoint.json folder)
      cp -r $j/$folder $j/curve.jsonl $j/zoo $tmp/stage/$n/ 2>/dev/null || { sleep ${CARRY_RETRY_WAIT:-5}; continue; }
      cmp -s $j/checkpoint.json $tmp/stage/$n/checkpoint.json && { ok=1; break; }
    done
    [ -n "$ok" ] || { echo "carry: $g/$n: no complete checkpoint could be taken"; failed=1; continue; }
    [ "$(steps $tmp/stage/$n/checkpoint.json)" -gt 0 ] || continue
    # progress.json at the checkpoint, so that the queue's estimate of the time left counts the carried part
    [ -f $j/progress.json ] && python3 -c "
import json, sys
total = json.load(open(sys.argv[1]))['total']; steps = json.load(open(sys.argv[2]))['timesteps']
json.dump({'timesteps': steps, 'total': total}, open(sys.argv[3], 'w'))" $j/progress.json $tmp/stage/$n/checkpoint.json \
      $tmp/stage/$n/progress.json
    tar -C $tmp/stage -cJf $tmp/$file $n
    entries+="100644 blob $(git -C $M hash-object -w $tmp/$file)"$'\t'"$file"$'\n'
    listing+="$g/$n at $(steps $tmp/stage/$n/checkpoint.json) steps, $(du -k $tmp/$file | cut -f1) KiB"$'\n'
  done; done
  if [ -n "$failed" ]; then echo "carry: branch $BRANCH left as it was; run save again"; return 1; fi
  if [ -z "$entries" ]; then
    unpin; rm -rf $CLONE
    git -C $M branch -D $BRANCH 2>/dev/null && echo "carry: nothing unfinished or unlanded; branch $BRANCH deleted" ||
      echo "carry: nothing unfinished or unlanded"
    return
  fi
  local tree commit
  tree=$(printf "%s" "$entries" | git -C $M mktree)
  commit=$(printf "%s, %s\n\n%s" "$SUBJECT" "$(date '+%F %H:%M')" "$listing" | git -C $M commit-tree $tree)
  git -C $M branch -f $BRANCH $commit
  pin $commit; keep_clone $commit
  printf "carry: %s on branch %s, checked out in %s, cloned in %s\n%s" "$commit" $BRANCH $PIN $CLONE "$listing"
}

restore() {
  if pgrep -f -- "experiments.grid.*--out $R/" >/dev/null; then echo "carry: a grid runs in $R; not restoring"; exit 1; fi
  local ref; ref=$(carry_ref)
  [ -n "$ref" ] || { echo "carry: no branch $BRANCH and no carry in $PIN, $CLONE or the objects; nothing to restore"; return; }
  if ! git -C $M rev-parse -q --verify $BRANCH >/dev/null; then
    git -C $M branch $BRANCH $ref; echo "carry: branch $BRANCH made again from $ref ($(git -C $M log -1 --format=%s $ref))"
  fi
  local tmp=$TMP/restore; rm -rf $tmp; mkdir $tmp
  local file g n live carried
  for file in $(git -C $M ls-tree --name-only $ref); do
    g=${file%+*}; g=${g//+//}; n=${file##*+}; n=${n%.tar.xz}; live=$R/$g/jobs/$n
    rm -rf $tmp/x; mkdir -p $tmp/x
    git -C $M cat-file blob $ref:$file | tar -C $tmp/x -xJf -
    if [ -f $live/result.json ]; then echo "carry: $g/$n finished here; skipped"; continue; fi
    if [ -f $tmp/x/$n/result.json ]; then
      mkdir -p $R/$g/jobs; rm -rf $live; mv $tmp/x/$n $live; echo "carry: $g/$n restored finished (land it)"; continue
    fi
    carried=$(steps $tmp/x/$n/checkpoint.json)
    if [ -f $live/checkpoint.json ] && [ "$(steps $live/checkpoint.json)" -ge $carried ]; then
      echo "carry: $g/$n is at or past the carry here; skipped"; continue
    fi
    mkdir -p $R/$g/jobs; rm -rf $live; mv $tmp/x/$n $live
    echo "carry: $g/$n restored at $carried steps"
  done
}

case $1 in
  save) save ;;
  restore) restore ;;
  every)  # every <minutes>: save, again and again (a session cut off before its stop keeps the last one)
    [[ $2 =~ ^[0-9]+$ ]] || { echo "usage: carry.sh every <minutes>"; exit 2; }
    while sleep $(( $2 * 60 )); do echo "[$(date +%H:%M:%S)]"; save || true; done ;;
  show) ref=$(carry_ref); [ -n "$ref" ] && git -C $M log -1 --format=%B $ref || echo "carry: no carry found" ;;
  *) echo "usage: carry.sh save | restore | every <minutes> | show"; exit 2 ;;
esac
