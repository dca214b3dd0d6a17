"""Bench suites: each turns (split, options) into episodes and runs one episode to metrics.

Workers of the process pool call `run_one` with a picklable `EpisodeJob`; the suite loads
whatever it needs (target sets, GT maps, models) lazily inside the worker.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TypedDict, cast

from onboard.bench.avs import (
    Episode,
    avs_bench_episodes,
    avs_gt_episodes,
    find_data_dir,
    load_gt_map,
    path_free_bound,
)
from onboard.bench.episode_runner import run_episode
from onboard.core.metrics import EpisodeMetrics
from onboard.core.sppp import DEFAULT_TTA_MODE
from onboard.errors import UserError
from onboard.planners import PLANNERS, make_planner

if TYPE_CHECKING:
    from onboard.bench.synth_suite import SynthJob


# What each TTA mode adapts unless --tta-scope says: the reference procedure adapts the whole
# encoder; the onboard mode the profiles' fast scope (LN2 + MLP + projection); habitat: no weights.
DEFAULT_SCOPE = {"reference": "full", "onboard": "mlp", "habitat": "head"}


@dataclass
class BenchOptions:
    suite: str
    split: str
    planner: str
    budget: int
    seed: int = 0
    tta: bool = False
    tta_scope: str = "head"
    data_dir: str | None = None
    sensor_border: int = 2
    extra: dict[str, Any] = field(default_factory=dict)  # suite-specific: model, TTA mode, detector...


class SuiteSpec(TypedDict):
    splits: tuple[str, ...]
    default_split: str
    maps: bool  # the suite has score maps (map-using planners can run)


SUITES: dict[str, SuiteSpec] = {
    "avs-bench": {"splits": ("val_in", "val_out"), "default_split": "val_in", "maps": False},
    "avs-gt": {"splits": ("gt",), "default_split": "gt", "maps": True},
    "synth": {"splits": ("in", "out"), "default_split": "out", "maps": True},
}


def validate(opts: BenchOptions) -> None:
    if opts.suite not in SUITES:
        raise UserError(f"unknown suite {opts.suite!r}; choose one of {', '.join(SUITES)}")
    spec = SUITES[opts.suite]
    if opts.split not in spec["splits"]:
        raise UserError(f"suite {opts.suite} has splits {', '.join(spec['splits'])}, not {opts.split!r}")
    if opts.planner not in PLANNERS:
        raise UserError(f"unknown planner {opts.planner!r}; choose one of {', '.join(PLANNERS)}")
    if opts.budget <= 0:
        raise UserError(f"--budget must be a positive number of moves, got {opts.budget}")
    if not spec["maps"] and make_planner(opts.planner).needs_map:
        raise UserError(
            f"planner {opts.planner!r} needs a score map, and suite {opts.suite} ships none "
            "(use --planner lawnmower, or --suite avs-gt / synth)"
        )
    if not 0 <= opts.sensor_border <= 11:
        raise UserError(f"--sensor-border must be 0..11 px, got {opts.sensor_border}")
    if opts.tta and opts.suite != "synth":
        raise UserError("--tta needs a model and its inputs: only --suite synth supports it")
    mode = opts.extra.get("tta_mode", DEFAULT_TTA_MODE)
    if "tta_flight" in opts.extra and mode != "onboard":
        raise UserError(
            f"--tta-flight is the onboard mode's flight rule; --tta-mode {mode} flies its own map"
        )


def episodes(opts: BenchOptions) -> list[Episode] | list[SynthJob]:
    if opts.suite == "avs-bench":
        return avs_bench_episodes(find_data_dir(opts.data_dir), opts.split)
    if opts.suite == "avs-gt":
        return avs_gt_episodes(find_data_dir(opts.data_dir))
    from onboard.bench.synth_suite import synth_episodes

    return synth_episodes(opts)


def run_one(ep: Episode | SynthJob, opts: BenchOptions) -> EpisodeMetrics:
    if opts.suite == "synth":
        from onboard.bench.synth_suite import run_synth_episode

        return run_synth_episode(cast("SynthJob", ep), opts)  # synth_episodes' jobs
    assert isinstance(ep, Episode)
    planner = make_planner(opts.planner)
    targets, score_map = ep.targets, None
    if ep.gt_path is not None:
        score_map, targets = load_gt_map(ep.gt_path)
    metrics, _ = run_episode(
        targets,
        ep.start,
        opts.budget,
        planner,
        score_map,
        seed=opts.seed + ep.index,
        gt_map=score_map,
        border_px=opts.sensor_border,
    )
    if score_map is not None:
        metrics.bound_frac = path_free_bound(score_map, targets, opts.budget, opts.sensor_border)
    return metrics
