"""Sweep the look-ahead planner's constants on SynthAVS, paired against Information Surfing.

    python -m onboard.bench.tune_lookahead --seed 1 --episodes 300 \\
        --grid "horizon=8,12,16 width=16,32" --json out/tune.json

Every configuration flies the same episodes (same world seed, same initial map from the compact
encoder, no TTA) as IS; the report gives found % and the paired difference to IS with a 95 %
confidence interval (normal approximation over episodes). Tune on one world seed and report on
another (`searchtta bench --seed`): docs/bench.md.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import multiprocessing
import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from onboard.bench.episode_runner import run_episode
from onboard.core.grid import nearest_cell
from onboard.planners.info_surfing import InformationSurfingPlanner
from onboard.planners.lookahead import LookaheadPlanner

if TYPE_CHECKING:
    from onboard.vision.encoder import SatelliteEncoder

# LookaheadPlanner keyword arguments: int or float values, as PARAMS converts each key
Config = dict[str, Any]

PARAMS = {
    "horizon": int,
    "width": int,
    "discount": float,
    "power": float,
    "bonus": float,
    "reach": float,
    "decay": float,
    "connectivity": int,
}


def parse_grid(text: str) -> list[Config]:
    """'horizon=8,12 width=32' -> every combination as keyword dicts."""
    axes = {}
    for part in text.split():
        key, _, vals = part.partition("=")
        if key not in PARAMS or not vals:
            raise SystemExit(f"bad grid entry {part!r}; keys: {', '.join(PARAMS)}")
        axes[key] = [PARAMS[key](v) for v in vals.split(",")]
    return [dict(zip(axes, combo, strict=True)) for combo in itertools.product(*axes.values())]


def paired_ci(diff: np.ndarray) -> tuple[float, float, float]:
    """(mean, low, high) of a paired difference, 95 % normal interval."""
    mean = float(diff.mean())
    half = 1.96 * float(diff.std(ddof=1)) / math.sqrt(len(diff)) if len(diff) > 1 else float("nan")
    return mean, mean - half, mean + half


_ENCODER: SatelliteEncoder | None = None


def _episode(job: tuple[str, int, int, int, list[Config]]) -> list[float]:
    global _ENCODER
    from onboard.bench.synth_suite import default_model_dir
    from onboard.sim.synthavs import generate_episode

    split, index, seed, budget, configs = job
    if _ENCODER is None:
        from onboard.vision.bundle import load_bundle
        from onboard.vision.encoder import SatelliteEncoder

        _ENCODER = SatelliteEncoder(load_bundle(default_model_dir()), intra_op_threads=1, inter_op_threads=1)
    ep = generate_episode(split, index, seed=seed)
    _ENCODER.encode(ep.tile)
    initial = _ENCODER.score_map(ep.query).planner
    out = []
    for cfg in [None, *configs]:
        planner = InformationSurfingPlanner() if cfg is None else LookaheadPlanner(**cfg)
        m, _ = run_episode(ep.targets, nearest_cell(*ep.start), budget, planner, initial, seed=seed + index)
        out.append(m.found_frac)
    return out


def decision_latency(split: str, seed: int, episodes: int, budget: int, cfg: Config) -> dict[str, float]:
    """Median / p95 of one next_cell call (this process, one thread) over whole episodes."""
    import time

    from onboard.bench.synth_suite import default_model_dir
    from onboard.core.episode import EpisodeState
    from onboard.sim.synthavs import generate_episode
    from onboard.vision.bundle import load_bundle
    from onboard.vision.encoder import SatelliteEncoder

    encoder = SatelliteEncoder(load_bundle(default_model_dir()), intra_op_threads=1, inter_op_threads=1)
    times = []
    for i in range(episodes):
        ep = generate_episode(split, i, seed=seed)
        encoder.encode(ep.tile)
        planner = LookaheadPlanner(**cfg)
        st = EpisodeState(ep.targets, nearest_cell(*ep.start), budget, connectivity=planner.connectivity)
        planner.reset(st, encoder.score_map(ep.query).planner)
        while not st.done:
            t0 = time.perf_counter()
            cell = planner.next_cell(st)
            times.append(time.perf_counter() - t0)
            st.step(cell)
    ms = 1e3 * np.array(times)
    return {
        "decisions": len(ms),
        "median_ms": float(np.median(ms)),
        "p95_ms": float(np.percentile(ms, 95)),
        "max_ms": float(ms.max()),
    }


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--split", default="out", choices=["in", "out"])
    p.add_argument("--seed", type=int, default=1, help="world seed of the tuning episodes (default 1)")
    p.add_argument("--episodes", type=int, default=300)
    p.add_argument("--budget", type=int, default=256)
    p.add_argument("--grid", default="horizon=12 width=32", help="space-separated key=v1,v2 axes")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--json", default=None, metavar="PATH")
    p.add_argument(
        "--latency",
        type=int,
        default=0,
        metavar="N",
        help="instead: time every decision of the first configuration over N episodes",
    )
    args = p.parse_args(argv)
    configs = parse_grid(args.grid)
    if args.latency:
        lat = decision_latency(args.split, args.seed, args.latency, args.budget, configs[0])
        print(f"{configs[0]}: {lat}")
        return 0
    jobs = [(args.split, i, args.seed, args.budget, configs) for i in range(args.episodes)]
    with ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("forkserver")) as pool:
        found = np.array(list(pool.map(_episode, jobs, chunksize=max(1, len(jobs) // (4 * args.workers)))))
    base = found[:, 0]
    rows = []
    print(f"IS: found {100 * base.mean():.2f} % ({args.split}, seed {args.seed}, {args.episodes} episodes)")
    for k, cfg in enumerate(configs, start=1):
        mean, lo, hi = paired_ci(100 * (found[:, k] - base))
        rows.append({**cfg, "found_pct": 100 * float(found[:, k].mean()), "vs_is": mean, "ci95": [lo, hi]})
        print(f"{cfg}: found {rows[-1]['found_pct']:.2f} %, vs IS {mean:+.2f} [{lo:+.2f}, {hi:+.2f}]")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        summary = {"split": args.split, "seed": args.seed, "episodes": args.episodes, "budget": args.budget}
        Path(args.json).write_text(
            json.dumps({**summary, "is_found_pct": 100 * float(base.mean()), "configs": rows}, indent=2)
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
