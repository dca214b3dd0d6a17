"""The `synth` bench suite: SynthAVS episodes, score map from the compact encoder bundle,
optional test-time adaptation, RMSE against the ground-truth map.

TTA here is synchronous (as in the paper's evaluation): after every step that triggers
(a new target, or 20 steps since the last update) the engine adapts and the planner gets the
new map if it passes the guard. The onboard runtime runs the same engine asynchronously.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from onboard.bench.episode_runner import run_episode
from onboard.core.grid import nearest_cell
from onboard.core.metrics import EpisodeMetrics, steps_to_first
from onboard.core.scoremap import NewMap, planner_map_problem
from onboard.core.sppp import DEFAULT_TTA_MODE, FLIGHT_RULE, should_trigger, tta_samples
from onboard.errors import UserError
from onboard.planners import make_planner
from onboard.sim.synthavs.detector import DetectorModel, EpisodeDetector

if TYPE_CHECKING:
    from onboard.bench.suites import BenchOptions
    from onboard.core.episode import EpisodeState
    from onboard.sim.synthavs.episode import Episode
    from onboard.vision.encoder import SatelliteEncoder
    from onboard.vision.tta import TTAEngine
    from onboard.vision.tta_onboard import HabitatTTA, OnboardTTA
    from onboard.vision.vit import ClipVisionTransformer

    Engine = TTAEngine | OnboardTTA | HabitatTTA  # what make_engine builds


def default_model_dir() -> Path:
    return Path(str(resources.files("onboard.assets") / "compact"))


@dataclass
class SynthJob:
    index: int
    name: str
    split: str


# (model dir, full-scope key) -> (encoder, full model or None): the last one loaded in this process
_CACHE: dict[tuple[object, str | None], tuple[SatelliteEncoder, ClipVisionTransformer | None]] = {}


def synth_episodes(opts: BenchOptions) -> list[SynthJob]:
    from onboard.sim.synthavs import SPLIT_SIZES

    _model(opts)  # fail early (one line) on a missing / corrupt bundle, before forking workers
    return [SynthJob(i, f"{opts.split}-{i:04d}", opts.split) for i in range(SPLIT_SIZES[opts.split])]


def _model(opts: BenchOptions) -> tuple[SatelliteEncoder, ClipVisionTransformer | None]:
    """(encoder, full model or None) for this process, loaded once."""
    key = (opts.extra.get("model"), opts.tta_scope if opts.tta else None)
    if key not in _CACHE:
        from onboard.vision.bundle import load_bundle
        from onboard.vision.encoder import SatelliteEncoder

        root = Path(opts.extra.get("model") or default_model_dir())
        bundle = load_bundle(root)
        precision = opts.extra.get("precision", "fp32")
        encoder = SatelliteEncoder(bundle, precision=precision, intra_op_threads=1, inter_op_threads=1)
        full = None
        if opts.tta and opts.tta_scope == "full":
            from onboard.vision.checkpoint import load_vit

            path = bundle.extra_path("full_weights", "--tta-scope full")  # sha256-checked on load
            full = load_vit(path, split_block=bundle.manifest.split_block)
        _CACHE.clear()
        _CACHE[key] = (encoder, full)
    return _CACHE[key]


def detector_model(opts: BenchOptions) -> DetectorModel:
    """The bench's detector (--detector-recall / --detector-fp-rate); default the perfect sensor."""
    try:
        return DetectorModel(
            recall=float(opts.extra.get("detector_recall", 1.0)),
            fp_per_step=float(opts.extra.get("detector_fp_rate", 0.0)),
        )
    except ValueError as exc:
        raise UserError(str(exc)) from None


def run_synth_episode(job: SynthJob, opts: BenchOptions) -> EpisodeMetrics:
    return fly_synth_episode(job, opts).metrics


@dataclass
class SynthFlight:
    """One bench episode's figures and what a picture of it needs (export/tta_figures.py)."""

    metrics: EpisodeMetrics
    state: EpisodeState
    # the planner maps flown: the query's, then every one TTA applied (NewMap.flown)
    maps: list[np.ndarray]


def fly_synth_episode(job: SynthJob, opts: BenchOptions) -> SynthFlight:
    """The bench's episode (the figures come from here too, so a picture shows what the bench
    measured)."""
    from onboard.sim.synthavs import generate_episode
    from onboard.sim.synthavs.episode import SPLIT_CODES

    ep = generate_episode(job.split, job.index, seed=opts.seed)
    encoder, full = _model(opts)
    encoder.encode(ep.tile)
    initial = encoder.score_map(ep.query).planner
    detector = EpisodeDetector(
        detector_model(opts),
        ep.targets,
        seed=(opts.seed, SPLIT_CODES[job.split], job.index),
        border_px=opts.sensor_border,
    )
    engine = _tta_engine(encoder, full, ep, opts) if opts.tta else None
    adapter = None if engine is None and detector.model.perfect else _adapter(engine, detector)
    maps = [initial]
    if adapter is not None:
        adapt = adapter

        def adapter(state: EpisodeState) -> NewMap | None:
            new = adapt(state)
            if new is not None:
                maps.append(new.flown)
            return new

    planner = make_planner(opts.planner)
    metrics, state = run_episode(
        ep.targets,
        nearest_cell(*ep.start),
        opts.budget,
        planner,
        initial,
        seed=opts.seed + job.index,
        adapter=adapter,
        gt_map=ep.gt_map,
        border_px=opts.sensor_border,
    )
    if not detector.model.perfect:  # found = true targets the detector reported (not just overflown)
        metrics.found = len(detector.reported)
        metrics.found_frac = metrics.found / metrics.total if metrics.total else float("nan")
        metrics.steps_to_first = steps_to_first(detector.true_per_step)
    return SynthFlight(metrics, state, maps)


def _tta_engine(
    encoder: SatelliteEncoder, full: ClipVisionTransformer | None, ep: Episode, opts: BenchOptions
) -> Engine:
    import copy

    from onboard.vision.preprocess import preprocess_rgb
    from onboard.vision.tta_onboard import make_engine

    kwargs: dict[str, Any] = {}
    if opts.tta_scope == "full" and opts.extra.get("tta_mode", DEFAULT_TTA_MODE) != "habitat":
        pre = encoder.bundle.manifest.preprocessing
        kwargs = {
            "full_model": copy.deepcopy(full),
            "pixels": preprocess_rgb(ep.tile, pre.image_size, tuple(pre.mean), tuple(pre.std)),
        }
    return make_engine(
        encoder,
        ep.query,
        mode=opts.extra.get("tta_mode", DEFAULT_TTA_MODE),
        scope=opts.tta_scope,
        lr_scale=opts.extra.get("lr_scale"),
        last_k=int(opts.extra.get("last_k", 1)),
        seed=opts.seed,
        fp_per_step=detector_model(opts).fp_per_step,
        flight=opts.extra.get("tta_flight", FLIGHT_RULE),
        **kwargs,
    )


def _adapter(engine: Engine | None, detector: EpisodeDetector) -> Callable[[EpisodeState], NewMap | None]:
    """Called after every step: the detector reports on the new cell (the start cell on the first
    call), and on a trigger the engine adapts on every sample so far. The perfect detector's counts
    are the episode's own (new targets per step); otherwise the confidence-weighted reports."""
    from onboard.vision.tta_onboard import new_map_of

    last = {"step": 0}

    def adapt(state: EpisodeState) -> NewMap | None:
        while len(detector.true_per_step) < len(state.trajectory):
            detector.observe(state.trajectory[len(detector.true_per_step)])
        if engine is None:
            return None
        step = state.steps_taken
        counts: Sequence[float]  # new targets per step, or the detector's confidence weights
        if detector.model.perfect:
            counts, reports = state.new_per_step, state.new_per_step[-1]
        else:
            counts, reports = detector.weight_per_step, detector.reports_per_step[-1]
        if not should_trigger(step, reports, last["step"]):
            return None
        last["step"] = step
        # core/sppp.tta_samples annotates its counts Sequence[int], but Sample counts are floats (its
        # own Sample type): drop this ignore once onboard/core widens it (warn_unused_ignores says so)
        samples = tta_samples(state.trajectory, counts)
        new_map = engine.update(samples, step)
        if new_map is None:  # the engine rejected its update: keep the current map
            return None
        new = new_map_of(engine, new_map)  # the planner's map and the engine's estimate beside it
        if planner_map_problem(new.flown, state.n) or planner_map_problem(new.estimate, state.n):
            return None  # guard: keep the map
        return new

    return adapt
