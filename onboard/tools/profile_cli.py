"""`searchtta profile`: measure what this machine sustains and check it against a device profile.

    searchtta profile --bundle onboard/assets/compact --profile x86-cpu-2 --json prof.json
    searchtta profile --arch vit-l-14-336 --profile x86-cpu-2 --json prof.json

Measured here, on this machine, in one run (details in docs/profiles.md): the first score map
(trunk + head + map; per trunk precision with a bundle), one TTA update (reset + one SPPP/Adam
step + map regeneration) for every scope side by side (head, last-k, mlp, full) with its ratio to
the reference procedure (whole-encoder forward + backward + Adam + forward) timed in the same run,
k-means regions, every planner's decision time and the peak memory of the runtime path (in a
fresh process when there is a bundle). Every figure is checked against the profile's `budgets`.

Why ~630 lines: `run_profile` measures every figure of one report in one run (same process,
same load), which is what makes its ratios meaningful; the verdict and the table read the same
keys. The fresh-process memory probe is in onboard/tools/runtime_probe.py.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from onboard.errors import UserError
from onboard.tools.runtime_probe import OrtOptions, profile_tiles, run_probe

if TYPE_CHECKING:
    from rich.console import Console

    from onboard.core.sppp import Sample
    from onboard.vision.bundle import ModelBundle
    from onboard.vision.encoder import SatelliteEncoder
    from onboard.vision.encoder_protocol import TorchHeadEncoder
    from onboard.vision.profiling import Timing, TorchTrunkEncoder
    from onboard.vision.tta import TTAEngine
    from onboard.vision.vit import ClipVisionTransformer

Say = Callable[[str], object]  # progress line sink (the console status)

ARCHS = {"vit-l-14-336": "CLIP ViT-L/14 @ 336, 512-d projection (the Search-TTA satellite encoder)"}
SCOPES = ("head", "last-k", "mlp", "full")  # onboard/vision/tta.py SCOPES (tests check they agree)
INT8_PARITY_MIN_COSINE = 0.999  # the int8 trunk is the default where its patches keep this cosine to fp32
BUDGET_SOURCES = {  # budget key -> (JSON key of the measured figure, kind of limit)
    "first_map_s": ("first_map_s", "max"),
    "tta_update_s": ("tta_update_s", "max"),
    "kmeans_s": ("kmeans_s", "max"),
    "planner_step_s": ("planner_step_s", "max"),
    "peak_rss_mb": ("peak_rss_mb", "max"),
    "min_speedup_vs_reference": ("speedup_vs_reference", "min"),
}
BUDGET_WORDS = {  # budget key -> (what was measured, unit)
    "first_map_s": ("first score map", "s"),
    "tta_update_s": ("TTA update", "s"),
    "kmeans_s": ("k-means regions", "s"),
    "planner_step_s": ("planner step", "s"),
    "peak_rss_mb": ("peak memory", "MiB"),
    "min_speedup_vs_reference": ("speed-up vs the reference update", "x"),
}
HELP = (
    __doc__
    + """
--arch builds the real architecture with random weights (timings of dense layers do not depend
on the weight values), so it works without a checkpoint; its trunk runs in torch fp32 unless
--arch-trunk onnx exports it to a temporary bundle first (slow for ViT-L: minutes). With
--bundle the trunk runs in onnxruntime with the profile's execution provider and precision, every
trunk precision of the bundle is timed, and its patch embeddings are compared with fp32 (cosine).
The full-encoder timings (scope full, reference) need the whole encoder in torch: for a bundle they
use its architecture with random weights. Slow procedures (over --slow-s seconds) run once.
"""
)


def _architecture(args: argparse.Namespace) -> ClipVisionTransformer:
    from onboard.vision.vit import ClipVisionConfig, ClipVisionTransformer, init_weights

    if args.arch_config:
        try:
            cfg = ClipVisionConfig.from_dict(json.loads(Path(args.arch_config).read_text()))
        except (OSError, ValueError) as exc:
            raise UserError(f"--arch-config {args.arch_config}: cannot read JSON ({exc})") from None
    else:
        cfg = ClipVisionConfig.vit_l14_336()
    split = cfg.num_hidden_layers - 1 if args.split_block is None else args.split_block
    return init_weights(ClipVisionTransformer(cfg, split_block=split), seed=0)


def _budget_checks(
    result: dict[str, Any], budgets: dict[str, float], scope: str
) -> dict[str, dict[str, Any]]:
    checks: dict[str, dict[str, Any]] = {}
    for key, limit in budgets.items():
        field, kind = BUDGET_SOURCES[key]
        value = result.get(field)
        if isinstance(value, dict):
            value = value.get(scope)
        passed = None if value is None else (value <= limit if kind == "max" else value >= limit)
        checks[key] = {"limit": limit, "kind": kind, "measured": value, "pass": passed}
    return checks


def planner_latencies(
    score_map: np.ndarray, n: int, steps: int, threads: int | None = None
) -> dict[str, dict[str, Any]]:
    """Median and p95 decision time of every registered planner, flying `steps` moves over the map
    (the runtime calls next_cell once per move, in its planner thread). `threads`: the profile's
    thread count, given to the planners that run a model (rl's onnxruntime session), as a mission
    builds them."""
    from onboard.core.episode import EpisodeState
    from onboard.planners import PLANNERS, THREADED_PLANNERS, make_planner
    from onboard.planners.base import Planner
    from onboard.vision.profiling import time_median

    out: dict[str, dict[str, Any]] = {}
    for name in PLANNERS:
        try:
            planner = make_planner(name, threads=threads)
            start = planner.start_cell((n // 2, n // 2), n)
            state = EpisodeState(
                targets=np.zeros((0, 2)), start=start, budget=10**6, n=n, connectivity=planner.connectivity
            )
            planner.reset(state, score_map, seed=0)

            def decide(p: Planner = planner, st: EpisodeState = state) -> None:
                st.step(p.next_cell(st))

            runs = time_median(decide, steps).runs_s
        except Exception as exc:  # noqa: BLE001 - e.g. a learned planner without its policy, or for another grid
            out[name] = {"unavailable": (str(exc).splitlines() or [type(exc).__name__])[0]}
            continue
        out[name] = {
            "median_s": float(np.median(runs)),
            "p95_s": float(np.percentile(runs, 95)),
            "decisions": len(runs),
        }
        if name in THREADED_PLANNERS:
            out[name]["threads"] = int(getattr(planner, "threads", threads or 1))
    return out


def _amount(value: float, unit: str) -> str:
    if unit == "x":
        return f"{value:.1f}x"
    if unit == "MiB":
        return f"{value:.0f} MiB"
    if unit == "s" and value < 1.0:
        return f"{1000.0 * value:.3g} ms"
    return f"{value:.3g} {unit}"


def verdict(profile: str, budgets: dict[str, dict[str, Any]], scope: str) -> str:
    """One line: every budget of the profile that was checked, measured against its limit, with units."""
    if not budgets:
        return f"profile {profile} sets no budgets: nothing was checked (budgets: in the profile, docs/profiles.md)"
    items, met = [], 0
    for key, b in budgets.items():
        what, unit = BUDGET_WORDS.get(key, (key, ""))
        what += f" (scope {scope})" if key == "tta_update_s" else ""
        op = "<=" if b["kind"] == "max" else ">="
        limit = _amount(b["limit"], unit)
        if b["pass"] is None:
            items.append(f"{what} not measured (budget {op} {limit})")
        elif b["pass"]:
            met += 1
            items.append(f"{what} {_amount(b['measured'], unit)} {op} {limit}")
        else:
            items.append(f"{what} {_amount(b['measured'], unit)} OVER BUDGET (needs {op} {limit})")
    n = len(budgets)
    head = f"all {n} budgets met" if met == n else f"{met} of {n} budgets met"
    return f"profile {profile}: {head}: " + "; ".join(items)


def _trunk_precisions(
    bundle: ModelBundle,
    providers: Sequence[str],
    ort: OrtOptions,
    tiles: list[np.ndarray],
    repeats: int,
    say: Say,
) -> dict[str, dict[str, Any]]:
    """Each trunk precision of the bundle: median run time and patch cosine vs the fp32 trunk."""
    from onboard.vision.bundle import HEAD_INPUT, HEAD_OUTPUT, TRUNK_INPUT, TRUNK_OUTPUT
    from onboard.vision.encoder import open_session
    from onboard.vision.preprocess import preprocess_rgb
    from onboard.vision.profiling import cosine_stats, time_median

    pre = bundle.manifest.preprocessing
    pixels = [preprocess_rgb(t, pre.image_size, tuple(pre.mean), tuple(pre.std)) for t in tiles]
    gpu = providers[0] != "CPUExecutionProvider"
    wanted = [p for p in ("fp32", "int8" if not gpu else "fp16") if bundle.find("trunk", p)]
    head32 = open_session(bundle.path("head", "fp32"), providers, ort.threads, allow_spinning=ort.spin)
    say(f"timing the {', '.join(wanted)} trunks (interleaved, so load changes hit them alike)")
    sessions = {
        p: open_session(bundle.path("trunk", p), providers, ort.trunk_threads, allow_spinning=ort.spin)
        for p in wanted
    }
    runs: dict[str, list[float]] = {p: [] for p in wanted}
    patches: dict[str, list[np.ndarray]] = {p: [] for p in wanted}
    for px in pixels:
        for precision, trunk in sessions.items():
            tokens = trunk.run([TRUNK_OUTPUT], {TRUNK_INPUT: px})[0]  # also the warm-up run
            patches[precision].append(head32.run([HEAD_OUTPUT], {HEAD_INPUT: tokens})[0][0])
        for _ in range(repeats):
            for precision, trunk in sessions.items():

                def run_trunk(px: np.ndarray = px, s: Any = trunk) -> object:  # s: an onnxruntime session
                    return s.run([TRUNK_OUTPUT], {TRUNK_INPUT: px})

                runs[precision].extend(time_median(run_trunk, 1).runs_s)
    out: dict[str, dict[str, Any]] = {}
    for precision in wanted:
        entry: dict[str, Any] = {
            "median_s": float(np.median(runs[precision])),
            "runs": len(runs[precision]),
            "file": bundle.path("trunk", precision).name,
        }
        if precision != "fp32":
            lo, mean = cosine_stats(np.concatenate(patches["fp32"]), np.concatenate(patches[precision]))
            entry.update(patch_cosine_vs_fp32_min=lo, patch_cosine_vs_fp32_mean=mean)
        out[precision] = entry
    return out


def _regen_time(engine: TTAEngine, repeats: int) -> float:
    """Median time of the new map alone (the regeneration part of an update), adapted weights as left."""
    from onboard.vision.profiling import time_median

    return time_median(engine.map_scores, repeats, warmup=1).median_s


def _precision_check(
    encoder: TorchHeadEncoder,
    query: np.ndarray,
    engine: TTAEngine,
    samples: Sequence[Sample],
    step: int,
    args: argparse.Namespace,
) -> dict[str, Any]:
    """The profile scope's update at fp32 beside its low-precision run: time and new-map difference."""
    from onboard.vision.profiling import time_median
    from onboard.vision.tta import TTAEngine

    exact = TTAEngine(encoder, query, scope=engine.scope, last_k=args.last_k, regions=engine.regions)
    t = time_median(lambda: exact.update(samples, step), args.repeats, warmup=1)
    a, b = exact.update(samples, step), engine.update(samples, step)
    return {
        "scope": engine.scope,
        "precision": engine.precision,
        "fp32_update_s": t.median_s,
        "planner_map_max_abs_diff": float(np.abs(a - b).max()),
        "planner_map_corr": float(np.corrcoef(a.ravel(), b.ravel())[0, 1]),
    }


def _first_maps(
    bundle: ModelBundle,
    providers: Sequence[str],
    ort: OrtOptions,
    tiles: list[np.ndarray],
    query: np.ndarray,
    repeats: int,
    say: Say,
) -> dict[str, dict[str, Any]]:
    """First score map (trunk + head + map, SatelliteEncoder as a mission builds it) per trunk
    precision of the bundle, interleaved run by run so load changes hit them alike."""

    gpu = providers[0] != "CPUExecutionProvider"
    wanted = [p for p in ("fp32", "int8" if not gpu else "fp16") if bundle.find("trunk", p)]
    say(f"first map per trunk precision ({', '.join(wanted)})")
    encoders = {p: ort.encoder(bundle, p, providers) for p in wanted}
    runs: dict[str, list[float]] = {p: [] for p in wanted}
    for enc in encoders.values():
        enc.encode(tiles[0])  # warm-up
    for _ in range(max(1, min(repeats, 3))):
        for p, enc in encoders.items():
            t0 = time.perf_counter()
            enc.encode(tiles[0])
            enc.score_map(query)
            runs[p].append(time.perf_counter() - t0)
    return {p: {"median_s": float(np.median(r)), "runs_s": r} for p, r in runs.items()}


def _slow(fn: Callable[[], object], slow_s: float, repeats: int) -> Timing:
    """Time fn once; if it was faster than slow_s, add repeats-1 more runs (median)."""
    from onboard.vision.profiling import Timing, time_median

    first = time_median(fn, 1)
    if first.median_s > slow_s or repeats == 1:
        return first
    more = time_median(fn, repeats - 1)
    runs = first.runs_s + more.runs_s
    return Timing(float(np.median(runs)), runs)


def run_profile(args: argparse.Namespace, say: Say = lambda _msg: None) -> dict[str, Any]:
    from onboard.core.episode import EpisodeState
    from onboard.core.regions import select_regions
    from onboard.device_profile import load_profile  # (onboard.config re-exports it)
    from onboard.planners.info_surfing import InformationSurfingPlanner
    from onboard.vision.preprocess import preprocess_rgb
    from onboard.vision.profiling import (
        ReferenceUpdate,
        TorchTrunkEncoder,
        peak_rss_mb,
        random_walk_samples,
        time_median,
    )
    from onboard.vision.tta import TTAEngine

    profile = load_profile(args.profile)
    scopes = [s.strip() for s in args.scopes.split(",") if s.strip()]
    if not scopes or any(s not in SCOPES for s in scopes):
        raise UserError(f"--scopes: choose from {', '.join(SCOPES)}, got {args.scopes!r}")
    if args.repeats < 1 or args.tiles < 1:
        raise UserError("--repeats and --tiles must be at least 1")
    threads = args.threads or profile.threads
    trunk_threads = args.trunk_threads or (
        threads if profile.trunk_threads is None else profile.trunk_threads
    )
    ort = OrtOptions(threads, trunk_threads, profile.spin_wait)
    torch.set_num_threads(threads)
    load_before = os.getloadavg()
    tiles, query = profile_tiles(args.tiles)
    result: dict[str, Any] = {
        "profile": profile.name,
        "profile_tta_scope": profile.tta.scope,
        "machine": {
            "cpus": os.cpu_count(),
            "threads": threads,
            "trunk_threads": trunk_threads,
            "ort_spin_wait": profile.spin_wait,
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "torch": torch.__version__,
            "load_avg_before": [round(x, 2) for x in load_before],
        },
    }
    tmp: tempfile.TemporaryDirectory[str] | None = None
    full_model: ClipVisionTransformer | None = None
    encoder: SatelliteEncoder | TorchTrunkEncoder
    providers = (profile.execution_provider,)
    if args.bundle:
        from onboard.vision.bundle import load_bundle

        say("verifying the bundle")
        bundle = load_bundle(args.bundle)
        precision = args.precision or profile.precision
        if bundle.find("trunk", precision) is None:
            raise UserError(
                f"bundle {bundle.root} has no {precision} trunk (profile {profile.name}); use --precision"
            )
        encoder = ort.encoder(bundle, precision, providers)
        result["source"] = {
            "bundle": str(bundle.root),
            "name": bundle.manifest.name,
            "trunk": f"onnxruntime {providers[0]} {precision}",
        }
        cfg = bundle.manifest.vision_config
    else:
        model = _architecture(args)
        cfg = model.config
        result["source"] = {"arch": args.arch_config or args.arch, "weights": "random (seed 0)"}
        if args.arch_trunk == "onnx":
            from export.satellite import export_bundle
            from onboard.vision.bundle import load_bundle

            say("exporting the random-weight model to a temporary ONNX bundle")
            tmp = tempfile.TemporaryDirectory(prefix="searchtta-profile-")
            int8 = (args.precision or profile.precision) == "int8"
            res = export_bundle(model, Path(tmp.name) / "b", int8=int8, fp16=False, parity_image_count=1)
            precision = "int8" if int8 and "int8" not in res.dropped else "fp32"
            bundle = load_bundle(res.bundle_dir)
            encoder = ort.encoder(bundle, precision, providers)
            result["source"]["trunk"] = f"onnxruntime {providers[0]} {precision} (temporary export)"
        else:
            encoder = TorchTrunkEncoder(model)
            result["source"]["trunk"] = (
                "torch fp32 (no ONNX export; the profile's provider/precision not used)"
            )
        full_model = model
    if query.shape != (cfg.projection_dim,):  # SynthAVS queries are 512-d; other widths: seeded random
        query = np.random.default_rng(0).normal(size=cfg.projection_dim).astype(np.float32)
    result["architecture"] = {
        "layers": cfg.num_hidden_layers,
        "width": cfg.hidden_size,
        "tokens": cfg.num_tokens,
        "split_block": encoder.split_block,
    }

    say("first score map (trunk + head + map)")
    first = time_median(lambda: (encoder.encode(tiles[0]), encoder.score_map(query)), 1)
    warm = _slow(
        lambda: (encoder.encode(tiles[0]), encoder.score_map(query)), args.slow_s, min(args.repeats, 3)
    )
    result["first_map_cold_s"] = first.median_s
    result["first_map_s"] = warm.median_s
    result["first_map_runs_s"] = list(warm.runs_s)

    say("k-means regions")
    patches = encoder.patch_embeddings()
    km = time_median(lambda: select_regions(patches, seed=0), args.repeats)
    regions = select_regions(patches, seed=0)
    result.update(kmeans_s=km.median_s, kmeans_runs_s=list(km.runs_s), regions_k=regions.k)

    samples = random_walk_samples(cfg.grid, args.steps, args.positives, seed=0)
    result["samples"] = {
        "count": len(samples),
        "unique_cells": len({c for c, _ in samples}),
        "positives": args.positives,
        "kind": "random walk, 4-connected, no reversals",
    }
    step = args.steps
    result["tta_update_s"], result["tta_update_runs_s"], result["tta_map_regen_s"] = {}, {}, {}
    tta_precision = args.tta_precision or profile.tta.precision
    result["tta_precision"] = tta_precision
    pixels = preprocess_rgb(tiles[0], cfg.image_size)
    for scope in [s for s in scopes if s != "full"]:
        say(f"TTA update, scope {scope}")
        engine = TTAEngine(
            encoder, query, scope=scope, last_k=args.last_k, regions=regions, precision=tta_precision
        )

        def update(engine: TTAEngine = engine) -> object:
            return engine.update(samples, step)

        t = time_median(update, args.repeats, warmup=1)
        result["tta_update_s"][scope], result["tta_update_runs_s"][scope] = t.median_s, list(t.runs_s)
        result["tta_map_regen_s"][scope] = _regen_time(engine, args.repeats)
        if tta_precision != "fp32" and scope == profile.tta.scope:
            result["tta_precision_check"] = _precision_check(encoder, query, engine, samples, step, args)
        del engine

    say("planner step (Information Surfing)")
    state = EpisodeState(targets=np.zeros((0, 2)), start=(cfg.grid // 2,) * 2, budget=10**6, n=cfg.grid)
    planner = InformationSurfingPlanner()
    planner.reset(state, encoder.score_map(query).planner, seed=0)
    ps = time_median(lambda: state.step(planner.next_cell(state)), max(50, args.repeats))
    result.update(planner_step_s=ps.median_s, planner_steps_timed=len(ps.runs_s))
    result["planner_decision_s"] = planner_latencies(
        encoder.score_map(query).planner, cfg.grid, max(50, args.repeats), threads=threads
    )
    gc.collect()
    result["peak_rss_mb"] = peak_rss_mb()  # the runtime path, before the whole-encoder procedures
    result["peak_rss_mb_source"] = "this process, before the whole-encoder procedures"
    if args.bundle or tmp is not None:  # a mission's memory: the runtime path alone, in a fresh process
        say("runtime path in a fresh process (peak RSS)")
        probe = run_probe(
            bundle=str(bundle.root),
            precision=precision,
            provider=providers[0],
            threads=threads,
            trunk_threads=trunk_threads,
            spin=profile.spin_wait,
            scope=profile.tta.scope,
            tta_precision=tta_precision,
            steps=args.steps,
            positives=args.positives,
        )
        result["runtime_path"] = probe
        result["peak_rss_mb_this_process"] = result["peak_rss_mb"]
        result["peak_rss_mb"] = probe["peak_rss_mb"]
        result["peak_rss_mb_source"] = (
            f"fresh process: bundle, {precision} trunk, first map, k-means, TTA scope {profile.tta.scope} "
            f"({tta_precision}) x2, planner (onboard.tools.profile_cli.runtime_probe)"
        )

    if full_model is None:
        from onboard.vision.vit import ClipVisionTransformer, init_weights

        full_model = init_weights(ClipVisionTransformer(cfg, split_block=encoder.split_block), seed=0)
        result["source"]["full_encoder"] = "same architecture, random weights (timing only)"
    if "full" in scopes:
        say("TTA update, scope full (whole encoder)")
        engine = TTAEngine(
            encoder, query, scope="full", full_model=full_model, pixels=pixels, regions=regions
        )
        t = _slow(lambda: engine.update(samples, step), args.slow_s, args.repeats)
        result["tta_update_s"]["full"], result["tta_update_runs_s"]["full"] = t.median_s, list(t.runs_s)
        del engine
        gc.collect()
    say("reference procedure (whole encoder forward + backward + Adam + forward)")
    ref = ReferenceUpdate(full_model, pixels, query, regions, encoder.logit_scale)
    t = _slow(lambda: ref.update(samples, step), args.slow_s, args.repeats)
    ref.release()
    result["reference_update_s"], result["reference_update_runs_s"] = t.median_s, list(t.runs_s)
    head = result["tta_update_s"].get(profile.tta.scope) or next(iter(result["tta_update_s"].values()), None)
    result["speedup_vs_reference"] = t.median_s / head if head else None
    result["speedup_vs_reference_by_scope"] = {k: t.median_s / v for k, v in result["tta_update_s"].items()}
    result["peak_rss_mb_total"] = peak_rss_mb()

    if args.bundle or tmp is not None:  # every trunk precision of the (possibly temporary) bundle
        result["trunk_precisions"] = _trunk_precisions(bundle, providers, ort, tiles, args.repeats, say)
        result["first_map_by_precision"] = _first_maps(
            bundle, providers, ort, tiles, query, args.repeats, say
        )
        tp = result["trunk_precisions"]
        if "int8" in tp and "fp32" in tp:
            result["int8_trunk_speedup_vs_fp32"] = tp["fp32"]["median_s"] / tp["int8"]["median_s"]
            result["int8_patch_cosine_min"] = tp["int8"]["patch_cosine_vs_fp32_min"]
            result["int8_parity_holds"] = result["int8_patch_cosine_min"] >= INT8_PARITY_MIN_COSINE
    if tmp is not None:
        tmp.cleanup()
    result["machine"]["load_avg_after"] = [round(x, 2) for x in os.getloadavg()]
    result["budgets"] = _budget_checks(result, profile.budgets, profile.tta.scope)
    verdicts = [c["pass"] for c in result["budgets"].values()]
    result["all_pass"] = bool(verdicts) and all(v is True for v in verdicts)
    return result


def _render(result: dict[str, Any], console: Console, scope: str) -> None:
    from rich.table import Table

    table = Table(title=f"searchtta profile: {result['profile']} ({result['source'].get('trunk')})")
    for col in ("measurement", "measured", "budget", "result"):
        table.add_column(col)
    budgets = result["budgets"]

    def row(label: str, value: float | None, key: str | None = None, unit: str = "s") -> None:
        b = budgets.get(key) if key else None
        text = "-" if value is None else _amount(value, unit or "x")  # sub-second figures in ms
        limit = (
            "-" if b is None else f"{'<=' if b['kind'] == 'max' else '>='} {_amount(b['limit'], unit or 'x')}"
        )
        met = {True: "[green]met[/green]", False: "[red]over budget[/red]", None: "not measured"}
        table.add_row(label, text, limit, "-" if b is None else met[b["pass"]])

    row("first score map (trunk + head)", result["first_map_s"], "first_map_s")
    for precision, entry in result.get("first_map_by_precision", {}).items():
        row(f"first score map, {precision} trunk", entry["median_s"])
    speedups = result.get("speedup_vs_reference_by_scope", {})
    for name, value in result["tta_update_s"].items():
        key = "tta_update_s" if name == scope else None
        regen = result.get("tta_map_regen_s", {}).get(name)
        what = f" (new map {_amount(regen, 's')})" if regen is not None else ""
        ratio = f", {speedups[name]:.0f}x faster than the reference" if name in speedups else ""
        row(f"TTA update, scope {name}{what}{ratio}", value, key)
    check = result.get("tta_precision_check")
    if check:
        row(
            f"TTA update, scope {check['scope']} at fp32 ({check['precision']} map differs by <= "
            f"{check['planner_map_max_abs_diff']:.3g})",
            check["fp32_update_s"],
        )
    row("reference update (whole encoder)", result["reference_update_s"])
    row(
        f"speed-up vs reference (scope {scope})",
        result["speedup_vs_reference"],
        "min_speedup_vs_reference",
        unit="",
    )
    row("k-means regions", result["kmeans_s"], "kmeans_s")
    row("planner step (IS)", result["planner_step_s"], "planner_step_s")
    for name, lat in result.get("planner_decision_s", {}).items():
        if "unavailable" in lat:
            table.add_row(f"planner decision, {name}", "unavailable", "-", lat["unavailable"][:60])
            continue
        on = f", {lat['threads']} thread{'s' if lat['threads'] != 1 else ''}" if "threads" in lat else ""
        row(f"planner decision, {name} (median, p95 {_amount(lat['p95_s'], 's')}{on})", lat["median_s"])
    label = "peak RSS, runtime path" + (" (fresh process)" if "runtime_path" in result else "")
    row(label, result["peak_rss_mb"], "peak_rss_mb", unit="MiB")
    row("peak RSS, incl. reference", result["peak_rss_mb_total"], unit="MiB")
    for precision, entry in result.get("trunk_precisions", {}).items():
        cos = entry.get("patch_cosine_vs_fp32_min")
        extra = f" (cos min {cos:.4f})" if cos is not None else ""
        table.add_row(f"trunk {precision}{extra}", f"{entry['median_s']:.4f} s", "-", "-")
    console.print(table)
    m = result["machine"]
    console.print(
        f"load average before {m['load_avg_before']} after {m['load_avg_after']} on {m['cpus']} CPUs"
    )


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    if bool(args.bundle) == bool(args.arch or args.arch_config):
        raise UserError("give exactly one of --bundle DIR, --arch NAME or --arch-config FILE")
    console = Console()
    with console.status("profiling") as status:
        result = run_profile(args, say=lambda msg: status.update(msg))
    from onboard.device_profile import load_profile  # (onboard.config re-exports it)

    _render(result, console, load_profile(args.profile).tta.scope)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    print(
        verdict(result["profile"], result["budgets"], load_profile(args.profile).tta.scope)
    )  # one line, unwrapped
    return 0 if result["all_pass"] or not args.strict else 1


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "profile",
        help="measure score-map, TTA, k-means and planner timings here and check a device profile's budgets",
        description=HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    src = p.add_mutually_exclusive_group()
    src.add_argument("--bundle", metavar="DIR", help="a model bundle (manifest.yaml + ONNX/safetensors)")
    src.add_argument("--arch", choices=sorted(ARCHS), help="; ".join(f"{k}: {v}" for k, v in ARCHS.items()))
    src.add_argument("--arch-config", metavar="FILE", help="an HF CLIPVisionConfig JSON (random weights)")
    p.add_argument("--profile", default="cpu-default", help="device profile name or YAML path (cpu-default)")
    p.add_argument("--json", metavar="PATH", help="write every figure and budget verdict as JSON")
    p.add_argument("--precision", choices=("fp32", "fp16", "int8"), help="override the profile's precision")
    p.add_argument("--threads", type=int, help="override the profile's thread count")
    p.add_argument(
        "--trunk-threads", type=int, help="override the profile's trunk_threads (the trunk session)"
    )
    p.add_argument(
        "--arch-trunk",
        choices=("torch", "onnx"),
        default="torch",
        help="--arch: run the trunk in torch (default) or export it to a temporary ONNX bundle",
    )
    p.add_argument("--split-block", type=int, help="--arch: first head block (default: the last block)")
    p.add_argument("--scopes", default=",".join(SCOPES), help=f"TTA scopes to time ({','.join(SCOPES)})")
    p.add_argument(
        "--tta-precision",
        choices=("fp32", "bf16"),
        help="override the profile's tta.precision (the new map's matmuls)",
    )
    p.add_argument("--last-k", type=int, default=1, help="blocks adapted by scope last-k (1)")
    p.add_argument("--steps", type=int, default=150, help="trajectory length of the TTA sample set (150)")
    p.add_argument("--positives", type=int, default=4, help="positive samples in the trajectory (4)")
    p.add_argument("--repeats", type=int, default=5, help="timed runs of each fast measurement (median, 5)")
    p.add_argument("--slow-s", type=float, default=5.0, help="a procedure slower than this runs once (5 s)")
    p.add_argument("--tiles", type=int, default=3, help="SynthAVS tiles for the precision comparison (3)")
    p.add_argument("--strict", action="store_true", help="exit 1 when a budget fails")
    p.set_defaults(func=run)
