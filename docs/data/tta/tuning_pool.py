import sys, numpy as np
# Round 11: pooled paired differences over tuning seeds of one ARM against REF and against no TTA (/tmp/t13 files).
# python docs/data/tta/tuning_pool.py PREFIX_FMT ARM REF SEEDS..., e.g.
# python docs/data/tta/tuning_pool.py "in_{s}_200_r1_fp0_b384_" hru2 hr 105 106 107 108 109 110 111 112
from pathlib import Path
fmt, arm, ref = sys.argv[1], sys.argv[2], sys.argv[3]
seeds = [s for s in sys.argv[4:] if (Path("/tmp/t13") / (fmt.format(s=s) + arm + ".npy")).exists()]
def load(a): return np.concatenate([np.load(f"/tmp/t13/{fmt.format(s=s)}{a}.npy") for s in seeds])
A, R, N = load(arm), load(ref), load("none")
for name, B in (("vs none", N), (f"vs {ref}", R)):
    d = 100 * (A[:, 0] - B[:, 0]); dr = A[:, 2] - B[:, 2]; n = len(d)
    print(f"{arm} {name} seeds {','.join(seeds)} n={n}: {d.mean():+.2f} +- {1.96*d.std(ddof=1)/np.sqrt(n):.2f} ({(d>0).sum()} higher, {(d<0).sum()} lower) rmse_last {np.nanmean(dr):+.4f} +- {1.96*np.nanstd(dr,ddof=1)/np.sqrt(n):.4f}")
d = 100 * (R[:, 0] - N[:, 0]); print(f"{ref} vs none: {d.mean():+.2f}")
