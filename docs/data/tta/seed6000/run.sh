#!/usr/bin/env bash
# Issue 13's rows on test world seed 6000 (never used for tuning; the round-8 default: the round-6
# default with the habitat fallback's revert): IS, 1,000 paired episodes each, the onboard default
# and the reference mode (docs/data/tta/rows.sh).
#   RL=1 also flies the rl planner's six rows, resumably.
#   bash docs/data/tta/seed6000/run.sh    (files land beside this script)
set -euo pipefail
exec bash "$(dirname "$0")/../rows.sh" 6000 "$(dirname "$0")"
