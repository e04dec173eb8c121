#!/bin/bash
if pgrep -f "experiments.grid" >/dev/null; then echo "a grid is running; not starting"; exit 1; fi
nohup bash $HOME/tad-runs/chain_m.sh > $HOME/tad-runs/chain.log 2>&1 &
echo started
