#!/usr/bin/env bash
# Issue 13's rows on one test world seed: IS, 1,000 paired episodes each (TTA vs its own no-TTA arm),
# the onboard default and the reference mode; files land in DIR. Called by seedNNNN/run.sh.
#   bash docs/data/tta/rows.sh SEED DIR
#   RL=1: also the rl planner's six rows; RL_DET=1: its two noisy-detector rows only
#   ROWS="in384 in256 ...": these IS rows in this order (default: all six); REF=0: no reference rows;
#   RL_ROWS="in384 ...": with RL=1, these rl rows in this order
# A row whose JSON exists is not flown again.
set -euo pipefail
seed=$1
d=$2
run() { local name=$1; shift; [ -f "$d/$name.json" ] || searchtta bench --quiet --suite synth --planner is --episodes 1000 --seed "$seed" --tta --baseline no-tta "$@" --json "$d/$name.json"; }
det=(--detector-recall 0.8 --detector-fp-rate 0.02)
args() {  # a row's split, budget and detector
  case $1 in
    out256) echo --split out --budget 256 ;;
    in256) echo --split in --budget 256 ;;
    det_out256) echo --split out --budget 256 "${det[@]}" ;;
    out384) echo --split out --budget 384 ;;
    in384) echo --split in --budget 384 ;;
    det_out384) echo --split out --budget 384 "${det[@]}" ;;
  esac
}
# shellcheck disable=SC2206  # ROWS's words are meant to split
rows=(${ROWS:-out256 in256 det_out256 out384 in384 det_out384})
# shellcheck disable=SC2046  # args' words are meant to split
for r in "${rows[@]}"; do run "$r" $(args "$r"); done
# the paper's procedure beside the default on the same episodes (issue 13: `--tta-mode reference`)
if [ "${REF:-1}" != 0 ]; then
  for r in "${rows[@]}"; do run "ref_$r" $(args "$r") --tta-mode reference --tta-scope mlp; done
fi
# the rl planner's rows (issue 13: "the same rows for the rl planner"): rl + TTA with its own no-TTA
# rl arm on the same episodes; long (on 2 workers an arm took 22-75 min on seeds 5000-6000 and
# 1.5-2 h on seed 7000), so resumable: an interrupted
# arm resumes from its journal (F.<key>.journal.jsonl beside the JSON) on the next run
rl_rows=()
# shellcheck disable=SC2206  # RL_ROWS's words are meant to split
[ -n "${RL:-}" ] && rl_rows=(${RL_ROWS:-in256 out256 det_out256 in384 out384 det_out384})
[ -z "${RL:-}" ] && [ -n "${RL_DET:-}" ] && rl_rows=(det_out256 det_out384)
for r in "${rl_rows[@]}"; do run "rl_$r" $(args "$r") --planner rl --workers 2 --resume; done
table() { local f=(); for r in "${rows[@]}"; do [ -f "$d/$1$r.json" ] && f+=("$d/$1$r.json"); done; [ ${#f[@]} -eq 0 ] || python docs/data/tta/results_table.py "${f[@]}"; }
table ""
table ref_
rl_files=()
for r in "${rl_rows[@]}"; do rl_files+=("$d/rl_$r.json"); done
[ ${#rl_files[@]} -eq 0 ] || python docs/data/tta/results_table.py "${rl_files[@]}"
