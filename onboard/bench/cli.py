"""`searchtta bench`: run a benchmark suite and report the paper's table columns."""

from __future__ import annotations

import argparse
import csv
import json
import math
import multiprocessing
import os
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from onboard.bench.journal import Journal, JournaledResults
from onboard.bench.suites import DEFAULT_SCOPE, SUITES, BenchOptions, episodes, run_one, validate
from onboard.core.metrics import BENCH_FIGURES, EpisodeMetrics, aggregate
from onboard.core.sppp import DEFAULT_TTA_MODE, FLIGHT_RULE, FLIGHT_RULES, TTA_MODES
from onboard.errors import UserError
from onboard.planners import PLANNERS

if TYPE_CHECKING:
    from onboard.bench.avs import Episode
    from onboard.bench.synth_suite import SynthJob

HELP = """\
Suites:
  avs-bench  the real AVS-Bench validation target sets (splits val_in, val_out; 4,000 episodes
             each). No maps ship for them, so only map-free planners (lawnmower) run there.
  avs-gt     the 776 ground-truth score maps with their targets (split gt); planners get the
             true map.
  synth      SynthAVS (splits in, out) with the compact model: map from the encoder, optional
             test-time adaptation (--tta, --tta-scope), RMSE against the true map.
Starts follow the reference (envs_val_starts.json, reversed, episode i -> entry i % 776);
the lawnmower starts top-left. Found % counts targets in the start window.

examples:
  searchtta bench --suite avs-bench --split val_out --planner lawnmower --budget 384
  searchtta bench --suite avs-gt --planner is --budget 256 --json out/is256.json
  searchtta bench --suite synth --planner is --episodes 200 --backend ray [--address HOST:6379]
"""


def journal_options(opts: BenchOptions) -> dict[str, Any]:
    """An arm's options as its journal keys them: with TTA also the TTA rule's constants, so a
    journal written under other constants is never resumed as if it were this rule's."""
    out = asdict(opts)
    if opts.tta:
        from onboard.vision.tta_onboard import rule_constants

        out["tta_rule"] = rule_constants()
    return out


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "bench",
        help="run a benchmark suite (AVS-Bench, ground-truth maps, SynthAVS)",
        description="Run a benchmark suite and report found %, bottom 5%/2%, steps to first "
        "target, explored % and RMSE.",
        epilog=HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--suite", default="avs-bench", help=f"one of {', '.join(SUITES)} (default avs-bench)")
    p.add_argument("--split", help="split of the suite (default: val_in / gt / out)")
    p.add_argument("--planner", default="lawnmower", help=f"one of {', '.join(PLANNERS)} (default lawnmower)")
    p.add_argument("--budget", type=int, default=256, help="moves per episode (paper: 256, 384)")
    p.add_argument("--episodes", type=int, default=None, help="run only the first N episodes (default: all)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    p.add_argument(
        "--backend",
        default="local",
        choices=["local", "ray"],
        help="local: a process pool on this machine (default); ray: the episodes as Ray tasks "
        "(same figures; needs the ray extra, see docs/bench.md)",
    )
    p.add_argument(
        "--address",
        default=None,
        metavar="ADDR",
        help="with --backend ray: a running Ray cluster (HOST:PORT, ray://HOST:PORT or auto); "
        "default: a local Ray instance on 127.0.0.1 for this run",
    )
    p.add_argument("--seed", type=int, default=0, help="base seed (episode i uses seed + i)")
    tta = p.add_mutually_exclusive_group()
    tta.add_argument("--tta", dest="tta", action="store_true", help="test-time adaptation (synth only)")
    tta.add_argument("--no-tta", dest="tta", action="store_false", help="no adaptation (default)")
    p.set_defaults(tta=False)
    p.add_argument(
        "--tta-mode",
        default=DEFAULT_TTA_MODE,
        choices=TTA_MODES,
        help="onboard (default): an SPPP-loss step on scope mlp (the gradient's direction for the perfect "
        "sensor, the reference sign step for a noisy detector) at 0.5/1/2x its length, kept only if it "
        "explains the detections better by 1.5 nats (0.5 with a noisy detector), back to the query's map "
        "when a kept one stops explaining them, and while it keeps none the habitat fit while that passes; "
        "reference: the paper's procedure (one Adam step from the base weights, scope full); habitat: one "
        "logit offset per habitat cluster (docs/tta.md)",
    )
    p.add_argument(
        "--tta-flight",
        default=None,
        choices=FLIGHT_RULES,
        help="the onboard mode's flight rule: union (default) - the planner flies max(adapted map, query's "
        "map), so TTA raises habitats the query missed but never lowers one it saw, and the RMSE columns "
        "score the adapted map; estimate - the planner flies the adapted map itself",
    )
    p.add_argument(
        "--tta-scope",
        default=None,
        choices=["head", "last-k", "mlp", "full"],
        help="what the onboard and reference modes adapt (default: mlp for onboard, full for reference)",
    )
    p.add_argument(
        "--baseline",
        default=None,
        choices=["no-tta", *TTA_MODES],
        help="also fly this arm on the same episodes and report paired differences with 95 %% CIs",
    )
    p.add_argument("--detector-recall", type=float, default=1.0, help="synth detector recall (default 1)")
    p.add_argument(
        "--detector-fp-rate",
        type=float,
        default=0.0,
        metavar="F",
        help="synth detector false positives per step (default 0: the perfect sensor)",
    )
    p.add_argument(
        "--sensor-border",
        type=int,
        default=2,
        metavar="PX",
        help="frame border the sensor never observes (reference environment: 2; 0 = the paper's "
        "lawnmower tables, which evidently count border targets, see docs/bench.md)",
    )
    p.add_argument(
        "--model", default=None, metavar="DIR", help="model bundle for synth (default: bundled compact)"
    )
    p.add_argument("--precision", default="fp32", choices=["fp32", "int8"], help="trunk precision (synth)")
    p.add_argument(
        "--lr-scale",
        type=float,
        default=None,
        help="reference-mode TTA learning-rate multiplier (default: the bundle's manifest per scope, "
        "else 1 = the paper's schedule)",
    )
    p.add_argument("--last-k", type=int, default=1, help="blocks adapted by --tta-scope last-k (default 1)")
    p.add_argument("--data", default=None, help="AVS-Bench folder (default: shared/data/avs-bench)")
    p.add_argument("--json", default=None, metavar="PATH", help="write results as JSON (+ per-episode CSV)")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted run of the same command: with --json, every finished episode "
        "is journaled beside PATH; --resume flies only the rest (same figures as one run)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


_OPTS: BenchOptions | None = None


def _init_worker(opts: BenchOptions) -> None:
    global _OPTS
    _OPTS = opts
    import torch  # one thread per worker process: the pool already uses every core

    torch.set_num_threads(1)


def _work(ep: Episode | SynthJob) -> tuple[int, EpisodeMetrics]:
    assert _OPTS is not None
    return ep.index, run_one(ep, _OPTS)


def run_bench(
    opts: BenchOptions,
    limit: int | None,
    workers: int | None,
    quiet: bool = False,
    backend: str = "local",
    address: str | None = None,
    json_path: Path | None = None,
    resume: bool = False,
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Fly the episodes; with `json_path`, each finished one is journaled beside it
    (onboard/bench/journal.py) and `resume` flies only those the journal does not hold."""
    if backend not in ("local", "ray"):
        raise UserError(f"--backend must be local or ray, got {backend!r}")
    if address is not None and backend != "ray":
        raise UserError("--address names a Ray cluster: it needs --backend ray")
    validate(opts)
    eps: Sequence[Episode | SynthJob] = episodes(opts)
    if limit is not None:
        if limit <= 0:
            raise UserError(f"--episodes must be positive, got {limit}")
        eps = eps[:limit]
    requested = workers  # ray: None = the cluster's CPUs
    workers = workers or os.cpu_count() or 1
    if workers <= 0:
        raise UserError(f"--workers must be positive, got {workers}")
    if resume and json_path is None:
        raise UserError("--resume continues the run journaled beside --json PATH: give --json")
    results: dict[int, EpisodeMetrics] = {}
    journal = None if json_path is None else Journal(json_path, journal_options(opts))
    if journal is not None:
        if journal.exists() and not resume:
            raise UserError(
                f"{journal.path} holds episodes of an interrupted run with these options: "
                "--resume continues it (or delete the file to start over)"
            )
        wanted = {ep.index for ep in eps}
        done = {i: m for i, m in journal.load().items() if i in wanted}
        journal.open(fresh=not resume)
        results = JournaledResults(journal, done)
    todo = [ep for ep in eps if ep.index not in results]
    t0 = time.perf_counter()
    progress = Progress(
        TextColumn(f"{opts.suite}/{opts.split} {opts.planner} B={opts.budget}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        disable=quiet,
        transient=True,
    )
    try:
        with progress:
            task = progress.add_task("bench", total=len(eps), completed=len(eps) - len(todo))
            if not todo:
                pass  # every episode is in the journal
            elif backend == "ray":
                from onboard.bench.ray_backend import run_ray

                workers = run_ray(
                    opts, todo, requested, address, results, lambda n: progress.advance(task, n)
                )
            elif workers == 1:
                _init_worker(opts)
                for ep in todo:
                    i, m = _work(ep)
                    results[i] = m
                    progress.advance(task)
            else:
                # forkserver, not fork: a forked child of a process with threads (Ray's, torch's,
                # onnxruntime's) can inherit a held lock or half-updated heap and crash (a segfault in
                # a worker's garbage collection was seen with Ray initialised in the parent)
                ctx = multiprocessing.get_context("forkserver")
                with ProcessPoolExecutor(
                    workers, mp_context=ctx, initializer=_init_worker, initargs=(opts,)
                ) as pool:
                    # one task per episode, taken as each finishes: the journal holds every finished
                    # episode (an interrupted rl row loses only the episodes in flight)
                    try:
                        for fut in as_completed([pool.submit(_work, ep) for ep in todo]):
                            i, m = fut.result()
                            results[i] = m
                            progress.advance(task)
                    except BaseException:  # Ctrl-C or a failed episode: drop the queue, not the journal
                        pool.shutdown(wait=False, cancel_futures=True)
                        raise
    finally:  # every finished episode is already flushed; the file is closed however the run ends
        if journal is not None:
            journal.close()
    wall = time.perf_counter() - t0
    ordered = [results[ep.index] for ep in eps]
    summary: dict[str, Any] = {
        "suite": opts.suite,
        "split": opts.split,
        "planner": opts.planner,
        "budget": opts.budget,
        "tta": opts.tta,
        **aggregate(ordered),
        "wall_s": round(wall, 3),  # this run's; resumed episodes were flown by an earlier one
        "resumed_episodes": len(eps) - len(todo),
        "workers": workers,
        "seed": opts.seed,
        "sensor_border": opts.sensor_border,
    }
    bounds = [m.bound_frac for m in ordered if m.bound_frac is not None and not math.isnan(m.bound_frac)]
    if bounds:  # avs-gt: found % if the top B+1 cells were visited (no path constraint)
        summary["path_free_bound_pct"] = 100.0 * float(np.mean(bounds))
    if opts.tta:
        summary["tta_scope"] = opts.tta_scope
        summary["tta_lr_scale"] = opts.extra.get("lr_scale")
        summary["tta_mode"] = opts.extra.get("tta_mode", DEFAULT_TTA_MODE)
        if summary["tta_mode"] == "onboard":
            summary["tta_flight"] = opts.extra.get("tta_flight", FLIGHT_RULE)
    if opts.suite == "synth":
        summary["detector_recall"] = opts.extra.get("detector_recall", 1.0)
        summary["detector_fp_per_step"] = opts.extra.get("detector_fp_rate", 0.0)
    rows = [{"index": ep.index, "name": ep.name, **asdict(m)} for ep, m in zip(eps, ordered, strict=True)]
    return summary, rows


def _fmt(v: object) -> str:
    if v is None:
        return "-"
    return f"{v:.2f}" if isinstance(v, float) else str(v)


def run(args: argparse.Namespace) -> int:
    split = args.split or (SUITES[args.suite]["default_split"] if args.suite in SUITES else "")
    opts = BenchOptions(
        suite=args.suite,
        split=split,
        planner=args.planner,
        budget=args.budget,
        seed=args.seed,
        tta=args.tta,
        tta_scope=args.tta_scope or DEFAULT_SCOPE[args.tta_mode],
        data_dir=args.data,
        sensor_border=args.sensor_border,
        extra={
            "model": args.model,
            "precision": args.precision,
            "lr_scale": args.lr_scale,
            "last_k": args.last_k,
            "tta_mode": args.tta_mode,
            **({"tta_flight": args.tta_flight} if args.tta_flight else {}),
            "detector_recall": args.detector_recall,
            "detector_fp_rate": args.detector_fp_rate,
        },
    )
    json_path = Path(args.json) if args.json else None
    try:
        summary, rows = run_bench(
            opts, args.episodes, args.workers, args.quiet, args.backend, args.address, json_path, args.resume
        )
    except KeyboardInterrupt:
        if json_path is not None:
            journal = Journal(json_path, journal_options(opts))
            print(
                f"searchtta bench: {len(journal.load())} finished episodes kept in {journal.path}; "
                "the same command with --resume flies the rest",
                file=sys.stderr,
            )
        raise
    console = Console()
    table = Table(
        title=f"searchtta bench: {opts.suite}/{opts.split}, {opts.planner}, B={opts.budget}"
        + (f", TTA ({opts.extra['tta_mode']}, {opts.tta_scope})" if opts.tta else "")
    )
    keys = ["episodes", *BENCH_FIGURES, "wall_s"]
    for k in keys:
        table.add_column(k.replace("_pct", " %").replace("_", " "), justify="right")
    table.add_row(*[_fmt(summary[k]) for k in keys])
    console.print(table)
    if "path_free_bound_pct" in summary:
        console.print(
            f"path-free bound (top B+1 cells of the map, no path): {summary['path_free_bound_pct']:.2f} % found"
        )
    if args.baseline:
        from onboard.bench.paired import run_baseline

        run_baseline(summary, rows, opts, args, run_bench, console)
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(summary, indent=2) + "\n")
        csv_path = path.with_suffix(".csv")
        with csv_path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
        console.print(f"wrote {path} and {csv_path}")
        Journal(path, journal_options(opts)).remove()  # the run is on disk: its journals are done
        if args.baseline:
            from onboard.bench.paired import baseline_options

            Journal(path, journal_options(baseline_options(opts, args.baseline))).remove()
    return 0
