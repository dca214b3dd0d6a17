#!/usr/bin/env bash
# Issue 13's rows on test world seed 5000 (never used for tuning; the round-6 default: habitat fallback, gradient direction for the perfect sensor): IS, 1,000 paired episodes each,
# the onboard default and the reference mode.
#   RL=1 also flies the rl planner's six rows (see below).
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
# the rl planner's rows (issue 13: "the same rows for the rl planner"), RL=1: rl + TTA with its own
# no-TTA rl arm on the same episodes; long (each arm 23-38 min on 2 workers, 12 arms), so resumable:
# an interrupted arm resumes from its journal (F.<key>.journal.jsonl beside the JSON) on the next run
if [ -n "${RL:-}" ]; then
  rl=(--planner rl --workers 2 --resume)
  run rl_in256 --split in --budget 256 "${rl[@]}"
  run rl_out256 --split out --budget 256 "${rl[@]}"
  run rl_det_out256 --split out --budget 256 "${det[@]}" "${rl[@]}"
  run rl_in384 --split in --budget 384 "${rl[@]}"
  run rl_out384 --split out --budget 384 "${rl[@]}"
  run rl_det_out384 --split out --budget 384 "${det[@]}" "${rl[@]}"
fi
python docs/data/tta/results_table.py "$d"/{out,in,det_out}256.json "$d"/{out,in,det_out}384.json
python docs/data/tta/results_table.py "$d"/ref_{out,in,det_out}256.json "$d"/ref_{out,in,det_out}384.json
[ -z "${RL:-}" ] || python docs/data/tta/results_table.py "$d"/rl_{out,in,det_out}256.json "$d"/rl_{out,in,det_out}384.json
