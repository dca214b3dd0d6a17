"""TTA-gain ratio (fast scope / full scope) on the same SynthAVS episodes, with a paired bootstrap CI.

    python docs/issue16/gain_ratio.py docs/issue16/mlp_s2000_lr1000 docs/issue16/full_s2000 out.json

Each argument is a `searchtta bench --baseline no-tta --json X.json` prefix (X.csv, X.baseline.csv).
"""

import csv
import json
import sys

import numpy as np


def found(path: str) -> dict[str, float]:
    with open(path) as f:
        return {r["index"]: 100.0 * float(r["found_frac"]) for r in csv.DictReader(f)}


def main(fast: str, full: str, out: str) -> None:
    a, fb = found(f"{fast}.csv"), found(f"{fast}.baseline.csv")
    b, bb = found(f"{full}.csv"), found(f"{full}.baseline.csv")
    keys = sorted(a, key=int)
    assert set(keys) == set(b) == set(fb) == set(bb), "not the same episodes"
    assert all(fb[k] == bb[k] for k in keys), "the two no-TTA baselines differ"
    ga = np.array([a[k] - fb[k] for k in keys])
    gb = np.array([b[k] - bb[k] for k in keys])
    rng = np.random.default_rng(0)
    boots = []
    for _ in range(10000):
        i = rng.integers(0, len(keys), len(keys))
        if gb[i].mean() > 0:
            boots.append(ga[i].mean() / gb[i].mean())
    d = ga - gb
    res = {
        "episodes": len(keys),
        "fast": fast,
        "full": full,
        "gain_fast_pct_points": float(ga.mean()),
        "gain_full_pct_points": float(gb.mean()),
        "ratio": float(ga.mean() / gb.mean()),
        "ratio_bootstrap_95": [float(np.percentile(boots, 2.5)), float(np.percentile(boots, 97.5))],
        "ratio_bootstrap_median": float(np.median(boots)),
        "fast_minus_full_pct_points": {
            "mean": float(d.mean()),
            "ci95_half": float(1.959964 * d.std(ddof=1) / np.sqrt(len(d))),
        },
        "bootstrap": "10000 resamples of episodes (paired: the same episodes in every arm), seed 0",
    }
    print(json.dumps(res, indent=1))
    with open(out, "w") as f:
        json.dump(res, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])
