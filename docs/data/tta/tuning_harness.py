"""Issue 13 tuning harness (tuning seeds only). Usage: exp.py SPLIT SEED N ARM [k=v ...]"""
import os; os.environ.setdefault("OPENBLAS_NUM_THREADS", "1"); os.environ.setdefault("OMP_NUM_THREADS", "1")
import sys; sys.path.insert(0, __import__("os").path.dirname(__file__))
import json, sys, time
from multiprocessing import Pool
import numpy as np

def run(args):
    split, seed, idx, arm, params = args
    import torch; torch.set_num_threads(1)
    from onboard.bench import synth_suite
    from onboard.bench.suites import BenchOptions
    import onboard.vision.tta_onboard as TO
    if arm == "oracle":
        from onboard.sim.synthavs import generate_episode
        from onboard.bench.episode_runner import run_episode
        from onboard.core.grid import nearest_cell
        from onboard.planners import make_planner
        ep = generate_episode(split, idx, seed=seed)
        g = ep.gt_map; g = (g - g.min()) / (g.max() - g.min())
        m, _ = run_episode(ep.targets, nearest_cell(*ep.start), params.get("budget", 256), make_planner("is"), g, seed=seed + idx, gt_map=ep.gt_map)
        return m.found_frac, m.rmse_first, m.rmse_last
    if arm == "gtswap":
        from onboard.sim.synthavs import generate_episode
        from onboard.bench.episode_runner import run_episode
        from onboard.core.grid import nearest_cell
        from onboard.planners import make_planner
        ep = generate_episode(split, idx, seed=seed)
        enc, _ = synth_suite._model(BenchOptions("synth", split, "is", 256))
        enc.encode(ep.tile); init = enc.score_map(ep.query).planner
        g = ep.gt_map; g = (g - g.min()) / (g.max() - g.min())
        at = params.get("at", 64)
        ad = lambda st: g if st.steps_taken == at else None
        m, _ = run_episode(ep.targets, nearest_cell(*ep.start), params.get("budget", 256), make_planner("is"), init, seed=seed + idx, adapter=ad, gt_map=ep.gt_map)
        return m.found_frac, m.rmse_first, m.rmse_last
    orig = TO.make_engine
    import variants
    cls = getattr(variants, params.pop("cls", "x"), None) or TO.OnboardTTA
    def me(encoder, query, mode="onboard", **kw):
        if mode == "onboard":
            return cls(encoder, query, fp_per_step=kw.get("fp_per_step", 0.0), **{k: v for k, v in params.items() if k not in ("budget", "recall", "fp")})
        return orig(encoder, query, mode=mode, **kw)
    TO.make_engine = me
    opts = BenchOptions("synth", split, "is", params.get("budget", 256), seed=seed, tta=(arm != "none"), tta_scope="head",
                        extra={"tta_mode": "onboard", "detector_recall": params.get("recall", 1.0), "detector_fp_rate": params.get("fp", 0.0)})
    m = synth_suite.run_synth_episode(synth_suite.SynthJob(idx, f"{split}{idx}", split), opts)
    return m.found_frac, m.rmse_first, m.rmse_last

if __name__ == "__main__":
    split, seed, n, arm = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
    params = {}
    for kv in sys.argv[5:]:
        k, v = kv.split("=")
        try: v = int(v)
        except ValueError:
            try: v = float(v)
            except ValueError: pass
        params[k] = v
    t = time.time()
    with Pool(int(params.pop("workers", 2))) as p:
        res = p.map(run, [(split, seed, i, arm, dict(params)) for i in range(n)], chunksize=4)
    r = np.array(res, dtype=float)
    tag = f"{split}_{seed}_{n}_{arm}_" + "_".join(f"{k}{v}" for k, v in sorted(params.items()))
    np.save(f"/tmp/tta_tuning/{tag}.npy", r)
    print(tag, f"found {100*np.nanmean(r[:,0]):.2f} rmse_last {np.nanmean(r[:,2]):.4f} wall {time.time()-t:.0f}s", flush=True)
