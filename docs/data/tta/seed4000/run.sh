#!/usr/bin/env bash
# Issue 13's rows on test world seed 4000 (never used for tuning; flown with the round-2 default):
# IS, 1,000 paired episodes each, the onboard default and the reference mode (docs/data/tta/rows.sh).
#   RL_DET=1 also flies the rl planner's noisy-detector rows (its other rows: docs/data/planners/run_table.sh).
#   bash docs/data/tta/seed4000/run.sh    (files land beside this script)
set -euo pipefail
exec bash "$(dirname "$0")/../rows.sh" 4000 "$(dirname "$0")"
