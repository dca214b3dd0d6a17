"""`searchtta run`: fly a search mission (the embedded SynthAVS demo by default)."""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from onboard.config import PLANNER_NAMES
from onboard.errors import UserError
from onboard.runtime.run_dir import TRACK_HEADER, RunDir  # noqa: F401  (TRACK_HEADER: track.csv's columns)

if TYPE_CHECKING:
    from onboard.config import MissionConfig
    from onboard.runtime.mission import MissionParts, MissionRunner
    from onboard.runtime.records import MissionResult, StepTaken

DEMO_MISSION_FILE = Path(__file__).resolve().parent.parent / "assets" / "demo" / "mission.yaml"
# Used when the package ships no demo mission file: a SynthAVS out-of-domain episode, compact model.
BUILTIN_DEMO = {
    "name": "demo",
    "scenario": {"synthavs": {"split": "out", "index": 3, "seed": 0}},
    "planner": "is",
    "budget": 256,
    "flight": {"energy_check": "cap"},  # SynthAVS' 2.6 km tile: fly what one battery can of the 256
    "output_dir": "runs/demo",
}

EPILOG = """\
examples:
  searchtta run                                   # the bundled SynthAVS demo, simulated vehicle
  searchtta run --mission my.yaml --speedup 20    # your mission, simulated, 20x real time
  searchtta run --mission my.yaml --vehicle udpin://127.0.0.1:14540   # PX4 over MAVLink (real time)
  searchtta sitl-lite --mission demo --speedup 20 &   # the test vehicle, home at the demo's start
  searchtta run --vehicle udpin://127.0.0.1:14540 --speedup 20         # the demo on it, one time base
  searchtta run --mission my.yaml --resume        # continue a killed mission from its checkpoint

time: with the simulated vehicle, flight runs on a simulated clock paced at --speedup times real
time (default 50: a 256-step mission flies ~40 simulated minutes in about a minute); moments when
the host is busy do not count as flight time. The TTA worker, its deadline (device profile), the
planner-stall limit and the loop-lag monitor run in real seconds, because compute is real. So at
a speed-up of S an update that takes L s reaches the planner about L*S simulated seconds after it
was submitted (summary: tta_staleness_steps_*); use --speedup 1 for timing-faithful runs.
exit codes: 0 budget flown, 1 mission ended early (safety reaction, vehicle error), 2 bad input or a
pre-flight refusal (area too far, budget beyond the battery, fence discarded by PX4; nothing armed
or taken off).
"""


def register(subparsers: Any) -> None:  # argparse's _SubParsersAction
    p = subparsers.add_parser(
        "run",
        help="fly a search mission (default: the bundled SynthAVS demo on the simulated vehicle)",
        description="Fly an autonomous visual-search mission: plan cell by cell, sense, fuse detections, "
        "refine the map by test-time adaptation in a worker, with safety reactions. Writes an event log, "
        "summary.json, map PNGs, an animated GIF and GeoJSON to the output directory.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--mission", type=Path, help="mission YAML (default: the bundled SynthAVS demo)")
    p.add_argument(
        "--vehicle",
        default="sim",
        help="'sim' (in-process SimVehicle, default) or a MAVLink URL such as udpin://127.0.0.1:14540",
    )
    p.add_argument(
        "--speedup",
        type=float,
        help="speed-up of the vehicle's clock: the simulated vehicle's (default: the mission's sim.speedup, 50), "
        "or a sped-up MAVLink simulator's (sitl-lite --speedup S: give the same S; default 1, real time)",
    )
    p.add_argument("--output", type=Path, help="output directory (default: the mission's output_dir)")
    p.add_argument("--profile", help="device profile name or YAML path (default: the mission's, cpu-default)")
    p.add_argument("--budget", type=int, help="override the mission budget (moves)")
    p.add_argument("--planner", choices=PLANNER_NAMES, help="override the mission planner")
    p.add_argument("--no-tta", action="store_true", help="fly on the initial map only")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--resume", action="store_true", help="continue the unfinished mission in the output directory"
    )
    g.add_argument(
        "--fresh",
        action="store_true",
        help="start over in an output directory that holds a mission (finished or not): its outputs are replaced",
    )
    p.add_argument("--json", type=Path, help="also write the summary to this file")
    p.add_argument(
        "--live-map",
        type=int,
        metavar="PORT",
        help="serve the live map web page on PORT (live_map.host, default 127.0.0.1; 0: any free port)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def load_config(args: argparse.Namespace) -> MissionConfig:
    import dataclasses

    from onboard.config import load_mission, parse_mission

    if args.mission is not None:
        cfg = load_mission(args.mission)
    elif DEMO_MISSION_FILE.exists():
        cfg = load_mission(DEMO_MISSION_FILE)
    else:
        cfg = parse_mission(BUILTIN_DEMO, "built-in demo mission", Path.cwd())
    changes = {}
    if args.output is not None:
        changes["output_dir"] = args.output
    if args.profile is not None:
        changes["profile"] = args.profile
    if args.budget is not None:
        if args.budget <= 0:
            raise UserError(f"--budget must be a positive integer, got {args.budget}")
        changes["budget"] = args.budget
    if args.planner is not None:
        changes["planner"] = args.planner
    if args.no_tta:
        changes["tta"] = dataclasses.replace(cfg.tta, enabled=False)
    if getattr(args, "live_map", None) is not None:
        if not 0 <= args.live_map <= 65535:
            raise UserError(f"--live-map must be a port number 0..65535, got {args.live_map}")
        changes["live_map"] = dataclasses.replace(cfg.live_map, enabled=True, port=args.live_map)
    return dataclasses.replace(cfg, **changes)


def prepare_output(out: Path, resume: bool, fresh: bool) -> dict[str, Any] | None:
    """The checkpoint to resume from, or None after clearing the outputs of a previous mission.

    A directory holding a mission (finished or not) is never overwritten silently: --resume
    continues an unfinished one, --fresh starts over.
    """
    from onboard.runtime.recorder import read_checkpoint

    ck = read_checkpoint(out)
    if resume:
        if ck is None:
            raise UserError(f"--resume: no checkpoint in {out}")
        if ck.get("finished"):
            raise UserError(f"--resume: the mission in {out} already finished ({ck.get('end_reason')})")
        return ck
    if ck is not None and not fresh:
        n = max(len(ck.get("counts", [])) - 1, 0)
        if ck.get("finished"):
            raise UserError(
                f"{out} holds a finished mission ({ck.get('end_reason')} at step {n}): "
                "--fresh to overwrite it, or --output DIR for a new directory"
            )
        raise UserError(
            f"{out} holds an unfinished mission (step {n}): --resume to continue it, --fresh to start over"
        )
    run = RunDir(out)
    run.clear()
    run.start_track()
    return None


def reserve_detector_port(parts: MissionParts) -> None:
    """Bind an external detector's UDP port before the flight: a port in use is exit 2 naming it."""
    bind = getattr(parts.source, "bind", None)
    if bind is not None:
        bind()


def run(args: argparse.Namespace) -> int:
    from onboard.device_profile import load_profile
    from onboard.runtime.assemble import build_parts
    from onboard.runtime.live_map import serve_live_map
    from onboard.runtime.mission import MissionRunner
    from onboard.runtime.outputs import mission_summary, write_outputs

    t0 = time.perf_counter()
    cfg = load_config(args)
    profile = load_profile(cfg.profile)
    out = Path(cfg.output_dir)
    checkpoint = prepare_output(out, args.resume, args.fresh)
    if args.speedup is not None and not (args.speedup > 0 and math.isfinite(args.speedup)):
        raise UserError(f"--speedup must be a finite number > 0, got {args.speedup}")
    parts = build_parts(cfg, profile, vehicle=args.vehicle, speedup=args.speedup)
    live = serve_live_map(cfg, parts, out)  # before the flight: a port in use is exit 2
    if live is not None:
        print(f"live map: {live.url}", flush=True)
    try:
        reserve_detector_port(parts)
        try:
            runner = MissionRunner(parts, out, checkpoint=checkpoint)
        except (ValueError, KeyError, TypeError, OSError) as exc:
            raise UserError(f"cannot resume from {out}/checkpoint.json: {exc}") from None
        result = _fly(runner, cfg, quiet=args.quiet)
        summary = mission_summary(result)
    finally:
        close = getattr(parts.source, "close", None)
        if close is not None:
            close()
        if live is not None:
            live.stop()
    summary["startup_s"] = round(result.started_wall - t0, 3)  # config, scenario, model, map, TTA warm-up
    t_out = time.perf_counter()
    paths = write_outputs(result, summary)
    summary["outputs_s"] = round(time.perf_counter() - t_out, 3)
    summary["total_wall_s"] = round(time.perf_counter() - t0, 3)
    paths["summary"].write_text(json.dumps(summary, indent=2))
    if args.json is not None:
        args.json.write_text(json.dumps(summary, indent=2))
    if summary["end_reason"] == "preflight_refused":  # nothing flown: the one line says why (exit 2)
        print(f"searchtta run: {summary['end_detail']}", file=sys.stderr)
        return 2
    _report(summary, paths)
    if summary["end_reason"] != "budget_end":
        print(
            f"searchtta run: mission ended early: {summary['end_reason']}: {summary['end_detail']}",
            file=sys.stderr,
        )
        return 1
    return 0


def _fly(runner: MissionRunner, cfg: MissionConfig, quiet: bool) -> MissionResult:
    if quiet:
        return asyncio.run(runner.run())
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from onboard.runtime import sinks

    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        refresh_per_second=4,
    ) as bar:
        task = bar.add_task(
            f"mission {cfg.name}", total=cfg.budget, completed=runner.state.steps_taken, info=""
        )

        def on_step(rec: StepTaken) -> None:
            info = f"detected {rec.targets_detected}" + (
                f"  tta {rec.tta.applied} applied / {rec.tta.fallbacks} fallback" if rec.tta else ""
            )
            bar.update(task, completed=rec.step, info=info)

        runner.subscribe(sinks.Progress(on_step))
        return asyncio.run(runner.run())


def _report(summary: dict[str, Any], paths: dict[str, Path]) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"mission {summary['mission']}: {summary['end_reason']}", show_header=False)
    for key in (
        "steps",
        "found_pct",
        "targets_detected",
        "detector_garbage_lines",
        "explored_pct",
        "flight_time_s",
        "distance_m",
        "tta_submitted",
        "tta_updates_applied",
        "tta_fallbacks",
        "tta_latency_mean_s",
        "tta_staleness_steps_mean",
        "clock_speedup",
        "loop_lag_max_ms",
        "loop_lag_tta_max_ms",
        "loop_lag_tta_on_cpu_max_ms",
        "loop_cpu_max_ms",
        "wall_s",
        "startup_s",
        "outputs_s",
        "total_wall_s",
    ):
        v = summary.get(key)
        t.add_row(key, f"{v:.3f}" if isinstance(v, float) else str(v))
    for name, p in paths.items():
        t.add_row(name, str(p))
    Console().print(t)
