#!/usr/bin/env bash
# Issue 13's rows on test world seed 5000 (never used for tuning; the round-6 default: habitat
# fallback, gradient direction for the perfect sensor): IS, 1,000 paired episodes each, the onboard
# default and the reference mode (docs/data/tta/rows.sh).
#   RL=1 also flies the rl planner's six rows, resumably.
#   bash docs/data/tta/seed5000/run.sh    (files land beside this script)
set -euo pipefail
exec bash "$(dirname "$0")/../rows.sh" 5000 "$(dirname "$0")"
