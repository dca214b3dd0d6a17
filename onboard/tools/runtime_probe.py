"""The runtime path alone, in a fresh process: what a mission holds in memory (the peak-RSS and
cold first-map figures of `searchtta profile`), and the onnxruntime session options of a run.

A child `python -c` runs `runtime_probe` and prints one `PROBE {json}` line (`run_probe` starts
it and reads that line); the child's own VmHWM is the figure (a child's ru_maxrss would report
the parent's peak).
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from onboard.errors import UserError

if TYPE_CHECKING:
    from onboard.vision.bundle import ModelBundle
    from onboard.vision.encoder import SatelliteEncoder


def profile_tiles(count: int) -> tuple[list[np.ndarray], np.ndarray]:
    """`count` SynthAVS out tiles (world seed 0) and the first episode query embedding."""
    from onboard.sim.synthavs.episode import generate_episode

    episodes = [generate_episode("out", i, seed=0) for i in range(max(1, count))]
    return [e.tile for e in episodes], episodes[0].query


PROBE = """
import json, sys
from onboard.tools.runtime_probe import runtime_probe
print("PROBE " + json.dumps(runtime_probe(**json.loads(sys.argv[1]))))
"""


def runtime_probe(
    bundle: str,
    precision: str,
    provider: str,
    threads: int,
    scope: str,
    tta_precision: str,
    steps: int,
    positives: int,
    trunk_threads: int | None = None,
    spin: bool | None = None,
) -> dict[str, Any]:
    """The runtime path alone, in a fresh process (what a mission holds): bundle, encoder at the
    profile's precision, first map, k-means regions, the TTA engine of the profile's scope and two
    updates, planner steps; its peak RSS and first-map time."""
    from onboard.core.episode import EpisodeState
    from onboard.core.regions import select_regions
    from onboard.planners.info_surfing import InformationSurfingPlanner
    from onboard.vision.bundle import load_bundle
    from onboard.vision.profiling import peak_rss_mb, random_walk_samples
    from onboard.vision.tta import TTAEngine

    torch.set_num_threads(threads)
    b = load_bundle(bundle)
    encoder = OrtOptions(threads, trunk_threads or threads, spin).encoder(b, precision, (provider,))
    tiles, query = profile_tiles(1)
    cfg = b.manifest.vision_config
    if query.shape != (cfg.projection_dim,):
        query = np.random.default_rng(0).normal(size=cfg.projection_dim).astype(np.float32)
    t0 = time.perf_counter()
    encoder.encode(tiles[0])
    base = encoder.score_map(query)
    first = time.perf_counter() - t0
    after_map = peak_rss_mb()
    regions = select_regions(encoder.patch_embeddings(), seed=0)
    engine = TTAEngine(encoder, query, scope=scope, regions=regions, precision=tta_precision)
    samples = random_walk_samples(cfg.grid, steps, positives, seed=0)
    for _ in range(2):
        engine.update(samples, steps)
    state = EpisodeState(targets=np.zeros((0, 2)), start=(cfg.grid // 2,) * 2, budget=10**6, n=cfg.grid)
    planner = InformationSurfingPlanner()
    planner.reset(state, base.planner, seed=0)
    for _ in range(10):
        state.step(planner.next_cell(state))
    return {
        "precision": precision,
        "scope": scope,
        "tta_precision": tta_precision,
        "threads": threads,
        "first_map_cold_s": first,
        "peak_rss_mb_after_first_map": after_map,
        "peak_rss_mb": peak_rss_mb(),
    }


@dataclass(frozen=True)
class OrtOptions:
    """onnxruntime session options of a run: head/TTA threads, trunk threads, spin-waiting."""

    threads: int
    trunk_threads: int
    spin: bool | None

    def encoder(self, bundle: ModelBundle, precision: str, providers: Sequence[str]) -> SatelliteEncoder:
        from onboard.vision.encoder import SatelliteEncoder

        return SatelliteEncoder(
            bundle,
            precision,
            providers,
            intra_op_threads=self.threads,
            trunk_threads=self.trunk_threads,
            allow_spinning=self.spin,
        )


def run_probe(**kwargs: object) -> dict[str, Any]:
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "-c", PROBE, json.dumps(kwargs)], capture_output=True, text=True, check=False
    )
    line = next((x for x in proc.stdout.splitlines() if x.startswith("PROBE ")), None)
    if proc.returncode or line is None:
        tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        raise UserError(f"runtime-path probe failed (exit {proc.returncode}): {tail}")
    probe: dict[str, Any] = json.loads(line[len("PROBE ") :])  # runtime_probe's dict, as JSON
    return probe
