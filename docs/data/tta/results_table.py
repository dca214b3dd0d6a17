"""Markdown rows of the issue-13 test-seed table from `searchtta bench ... --baseline X --json F` outputs.

    python docs/data/tta/results_table.py docs/data/tta/seed2000/*.json
"""

import json
import sys
from pathlib import Path


def ci(e, digits=2):
    if e["mean"] is None:
        return "-"
    return f"{e['mean']:+.{digits}f} [{e['ci_low']:+.{digits}f}, {e['ci_high']:+.{digits}f}]"


print("| run | split | B | detector | episodes | arm found % | baseline found % | found % diff [95 % CI] "
      "| bottom 5 % diff | RMSE first -> last (arm) | RMSE last diff | flown map's RMSE last diff |")
print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
for f in sys.argv[1:]:
    s = json.loads(Path(f).read_text())
    p, b = s["paired"], s["baseline"]
    det = "perfect" if s.get("detector_recall", 1) == 1 and not s.get("detector_fp_per_step") else (
        f"recall {s['detector_recall']:g}, {s['detector_fp_per_step']:g} FP/step")
    who = "" if s.get("planner", "is") == "is" else f"{s['planner']}: "  # the IS rows keep their label
    print(f"| {who}{p['arm']} vs {p['baseline']} | {s['split']} | {s['budget']} | {det} | {p['episodes']} "
          f"| {s['found_pct']:.2f} | {b['found_pct']:.2f} | {ci(p['found_pct'])} | {ci(p['found_pct_bot5'])} "
          f"| {s['rmse_first']:.3f} -> {s['rmse_last']:.3f} | {ci(p['rmse_last'], 3)} "
          f"| {ci(p['rmse_flown_last'], 3) if 'rmse_flown_last' in p else '-'} |")
