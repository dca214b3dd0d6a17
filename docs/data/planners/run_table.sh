#!/usr/bin/env bash
# Issue 12's planner table: every arm on the same episodes (synth world seed 4000, which no
# planner or TTA constant was tuned on; avs-gt: all 776 GT maps), then table.py.
#   bash docs/data/planners/run_table.sh [OUT_DIR]
#   env: BUDGETS="256 384" (default both), RL_EPISODES=100, RL_SUITES="gt out in", WORKERS (bench default)
# A row whose JSON exists is not flown again, and a row cut short resumes from its journal
# (--resume, docs/bench.md "Long runs"), so the script can be stopped and run again. The IS + TTA rows are issue
# 13's runs on the same seed (docs/data/tta/seed4000: their baseline arm is IS without TTA).
set -euo pipefail
out=${1:-docs/data/planners/seed4000}
budgets=${BUDGETS:-256 384}
rl_eps=${RL_EPISODES:-100}
rl_suites=${RL_SUITES:-gt out in}
workers=()
[ -n "${WORKERS:-}" ] && workers=(--workers "$WORKERS")
mkdir -p "$out"
run() { local name=$1; shift; [ -f "$out/$name.json" ] || searchtta bench --quiet --resume "${workers[@]}" "$@" --json "$out/$name.json"; }
for b in $budgets; do
  for p in lawnmower is greedy lookahead; do run "gt_${p}_$b" --suite avs-gt --planner $p --budget $b; done
  for split in out in; do
    for p in lawnmower is greedy lookahead; do
      run "${split}_${p}_$b" --suite synth --split $split --planner $p --budget $b --episodes 1000 --seed 4000
    done
  done
done
# rl costs 5-9 s per episode on this 2-core CPU (a 6-layer transformer over 576 nodes per move)
for b in $budgets; do
  for s in $rl_suites; do
    if [ "$s" = gt ]; then run "gt_rl_$b" --suite avs-gt --planner rl --budget $b --episodes "$rl_eps"
    else run "${s}_rl_$b" --suite synth --split $s --planner rl --budget $b --episodes "$rl_eps" --seed 4000; fi
  done
done
# rl + TTA (env RL_TTA_SUITES, default none; e.g. "out in"): only the TTA arm is flown - table.py pairs it
# by episode with the plain rl row of the same suite and budget (same seed, same episodes), which is the
# --baseline no-tta arm without flying it a second time
for b in $budgets; do
  for s in ${RL_TTA_SUITES:-}; do
    run "${s}_rl_tta_$b" --suite synth --split $s --planner rl --tta --budget $b --episodes "$rl_eps" --seed 4000
  done
done
# the IS + TTA rows are issue 13's (docs/data/tta/seed4000); the table is drawn only for the seed-4000 set
tta=docs/data/tta/seed4000
if [ "$out" = docs/data/planners/seed4000 ]; then
  python docs/data/planners/table.py "$out"/*.json "$tta"/{out,in}{256,384}.json --md "$out/table.md" --png docs/img/planner_table_seed4000.png \
    --into docs/bench.md
else
  python docs/data/planners/table.py "$out"/*.json --md "$out/table.md"
fi
