#!/usr/bin/env bash
# Issue 13's rows on test world seed 7000 (never used for tuning; the round-12 default: the round-8
# rule with the union flight rule - the planner flies max(estimate, query's map), the RMSE columns
# score the estimate): IS, 1,000 paired episodes each, the onboard default and the reference mode
# (docs/data/tta/rows.sh; ROWS, REF and RL as there).
#   bash docs/data/tta/seed7000/run.sh    (files land beside this script)
set -euo pipefail
exec bash "$(dirname "$0")/../rows.sh" 7000 "$(dirname "$0")"
