#!/usr/bin/env bash
# Issue 13's rows on test world seed 5000 (never used for tuning; the round-6 default: habitat fallback, gradient direction for the perfect sensor): IS, 1,000 paired episodes each,
# the onboard default and the reference mode.
#   RL_DET=1 also flies the rl planner's noisy-detector rows (see below).
#   bash docs/data/tta/seed5000/run.sh    (files land beside this script)
set -euo pipefail
d=$(dirname "$0")
run() { local name=$1; shift; [ -f "$d/$name.json" ] || searchtta bench --quiet --suite synth --planner is --episodes 1000 --seed 5000 --tta --baseline no-tta "$@" --json "$d/$name.json"; }
det=(--detector-recall 0.8 --detector-fp-rate 0.02)
run out256 --split out --budget 256
run in256 --split in --budget 256
run det_out256 --split out --budget 256 "${det[@]}"
run out384 --split out --budget 384
run in384 --split in --budget 384
run det_out384 --split out --budget 384 "${det[@]}"
# the paper's procedure beside the default on the same episodes (issue 13: `--tta-mode reference`)
ref=(--tta-mode reference --tta-scope mlp)
run ref_out256 --split out --budget 256 "${ref[@]}"
run ref_in256 --split in --budget 256 "${ref[@]}"
run ref_det_out256 --split out --budget 256 "${ref[@]}" "${det[@]}"
run ref_out384 --split out --budget 384 "${ref[@]}"
run ref_in384 --split in --budget 384 "${ref[@]}"
run ref_det_out384 --split out --budget 384 "${ref[@]}" "${det[@]}"
# the rl planner's noisy-detector rows (issue 13: "the same rows for the rl planner"), RL_DET=1:
# rl + TTA with its no-TTA arm on the same episodes; long (2 arms x 23-38 min on 2 workers, B = 256 and 384), so resumable
if [ -n "${RL_DET:-}" ]; then
  run rl_det_out256 --planner rl --split out --budget 256 "${det[@]}" --workers 2 --resume
  run rl_det_out384 --planner rl --split out --budget 384 "${det[@]}" --workers 2 --resume
fi
python docs/data/tta/results_table.py "$d"/{out,in,det_out}256.json "$d"/{out,in,det_out}384.json
python docs/data/tta/results_table.py "$d"/ref_{out,in,det_out}256.json "$d"/ref_{out,in,det_out}384.json
[ -z "${RL_DET:-}" ] || python docs/data/tta/results_table.py "$d"/rl_det_out{256,384}.json
