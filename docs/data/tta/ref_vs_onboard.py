"""Reference minus onboard per episode on a test seed (found % points, last-map RMSE; 95 % CI, normal approx.).

    python docs/data/tta/ref_vs_onboard.py [DIR]   # reads DIR/{,ref_}ROW.csv (default docs/data/tta/seed4000), paired by index
"""
import csv
import sys
from pathlib import Path

from onboard.bench.paired import mean_ci

d = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/data/tta/seed4000")


def load(name):
    return {int(r["index"]): r for r in csv.DictReader(open(d / name))}


for row in ["out256", "in256", "det_out256", "out384", "in384", "det_out384"]:
    ref, onboard = load(f"ref_{row}.csv"), load(f"{row}.csv")
    if ref.keys() != onboard.keys():
        raise SystemExit(f"{row}: the two arms did not fly the same episodes")
    out = [row]
    for key, scale in (("found_frac", 100), ("rmse_last", 1)):
        e = mean_ci([(float(ref[i][key]) - float(onboard[i][key])) * scale for i in sorted(ref)])
        out.append(f"{key} {e['mean']:+.3f} [{e['ci_low']:+.3f}, {e['ci_high']:+.3f}] n={e['n']}")
    print(" | ".join(out))
