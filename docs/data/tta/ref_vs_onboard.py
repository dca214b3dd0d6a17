"""Reference minus onboard per episode on test seed 4000 (found % points, last-map RMSE; 95 % CI, normal approx.).

    python docs/data/tta/ref_vs_onboard.py      # reads docs/data/tta/seed4000/{,ref_}ROW.csv, paired by index
"""
import csv, math
d = "docs/data/tta/seed4000/"
def load(f): return {int(r["index"]): r for r in csv.DictReader(open(d + f))}
for row in ["out256", "in256", "det_out256", "out384", "in384", "det_out384"]:
    a, b = load(f"ref_{row}.csv"), load(f"{row}.csv")
    out = [row]
    for key, scale in (("found_frac", 100), ("rmse_last", 1)):
        x = [(float(a[i][key]) - float(b[i][key])) * scale for i in sorted(a)]
        n = len(x); m = sum(x) / n; sd = math.sqrt(sum((v - m) ** 2 for v in x) / (n - 1)); h = 1.959964 * sd / math.sqrt(n)
        out.append(f"{key} {m:+.3f} [{m-h:+.3f}, {m+h:+.3f}] n={n}")
    print(" | ".join(out))
