# grids.sh, sourced by the grid scripts: the rows of grids.txt, which lies beside it.
GRIDS_TXT=$(dirname "${BASH_SOURCE[0]}")/grids.txt
grid_rows() { grep -v -e '^#' -e '^$' "$GRIDS_TXT"; }
grid_names() { grid_rows | cut -d'|' -f1 | xargs; }
grid_folders() { grid_rows | cut -d'|' -f5 | xargs; }  # every run folder, under ~/tad-runs
# grid <name>: sets wt, commit, env, folders, results, budget, algos and label from the grid's row
grid() {
  local row; row=$(grid_rows | awk -F'|' -v n="$1" '$1 == n')
  [ -n "$row" ] || { echo "$(basename "$0"): unknown grid '$1' (grids: $(grid_names))" >&2; return 2; }
  IFS='|' read -r _ wt commit env folders results budget algos label <<< "$row"
}
# grid_results <run folder>: the folder under results/ of the grid that runs in it; fails for none
grid_results() {
  grid_rows | awk -F'|' -v f="$1" '{n = split($5, a, " "); for (i = 1; i <= n; i++) if (a[i] == f) {print $6; found = 1}}
    END {exit !found}'
}
