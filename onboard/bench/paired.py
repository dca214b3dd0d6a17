"""Paired comparison of two bench arms flown on the same episodes (`searchtta bench --baseline`).

A gain is read off the per-episode differences, never off two unpaired tables: both arms fly
the same episodes (same world seed, tiles, targets, starts, planner seeds and detector draws), so
episode-to-episode spread cancels and what is left is the effect plus the arms' own chaos (a
planner that gets a different map takes a different path). For every figure the report gives
the mean difference (arm - baseline) and a 95 % confidence interval from the normal
approximation over episodes (mean +- 1.96 sd / sqrt(n)), with the counts of episodes whose
figure went higher and lower (for RMSE, lower is better).

Bottom 5 % / 2 % are paired on the same episodes: the subset is chosen by the initial map's
quality at the targets, which both arms share. RMSE also gets the arm's own last-minus-first
difference (did adaptation bring the map nearer the ground truth in this arm?), and the map the
planner flew at the end beside the estimate (`rmse_flown_last`: the onboard mode's union flight
rule flies another map than the estimate that rmse_* score).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, TypedDict

import numpy as np

from onboard.bench.suites import DEFAULT_SCOPE
from onboard.core.metrics import EpisodeMetrics

if TYPE_CHECKING:
    from pathlib import Path

    from rich.console import Console

    from onboard.bench.suites import BenchOptions

Z95 = 1.959964
# cli.run_bench(opts, limit, workers, quiet, backend, address, json_path, resume) -> (summary, rows)
RunBench = Callable[
    ["BenchOptions", "int | None", "int | None", bool, str, "str | None", "Path | None", bool],
    "tuple[dict[str, Any], list[dict[str, Any]]]",
]


class MeanCI(TypedDict):
    mean: float | None  # None: no finite difference
    ci_low: float | None
    ci_high: float | None
    n: int
    higher: int  # episodes whose figure went up (arm > baseline)
    lower: int


def mean_ci(diff: Sequence[float | None] | np.ndarray) -> MeanCI:
    """Mean and 95 % normal-approximation interval of paired differences."""
    d = np.asarray([x for x in diff if x is not None and not math.isnan(x)], dtype=float)
    if d.size == 0:
        return {"mean": None, "ci_low": None, "ci_high": None, "n": 0, "higher": 0, "lower": 0}
    half = Z95 * float(d.std(ddof=1)) / math.sqrt(d.size) if d.size > 1 else float("nan")
    mean = float(d.mean())
    return {
        "mean": mean,
        "ci_low": mean - half,
        "ci_high": mean + half,
        "n": int(d.size),
        "higher": int((d > 0).sum()),
        "lower": int((d < 0).sum()),
    }


def bottom_indices(quality: np.ndarray, frac: float) -> np.ndarray:
    """Episodes whose initial map quality is in the lowest `frac` (stable order, as aggregate())."""
    ok = np.nonzero(~np.isnan(quality))[0]
    k = max(1, int(math.ceil(frac * len(ok))))
    return ok[np.argsort(quality[ok], kind="stable")[:k]]


def paired_report(arm: Sequence[EpisodeMetrics], base: Sequence[EpisodeMetrics]) -> dict[str, Any]:
    """Paired differences arm - baseline per figure (found in points, RMSE in map units)."""
    if len(arm) != len(base) or not arm:
        raise ValueError(f"paired arms need the same episodes, got {len(arm)} and {len(base)}")
    found_a = 100.0 * np.array([m.found_frac for m in arm])
    found_b = 100.0 * np.array([m.found_frac for m in base])
    q = np.array([np.nan if m.map_quality is None else m.map_quality for m in base])
    qa = np.array([np.nan if m.map_quality is None else m.map_quality for m in arm])
    if not np.allclose(q, qa, equal_nan=True):
        raise ValueError("paired arms have different initial maps: not the same episodes")
    out: dict[str, Any] = {"episodes": len(arm), "found_pct": mean_ci(found_a - found_b)}
    for key, frac in (("found_pct_bot5", 0.05), ("found_pct_bot2", 0.02)):
        idx = bottom_indices(q, frac) if np.any(~np.isnan(q)) else np.zeros(0, int)
        out[key] = mean_ci(found_a[idx] - found_b[idx])
    out["explored_pct"] = mean_ci(
        [100.0 * (a.explored_frac - b.explored_frac) for a, b in zip(arm, base, strict=True)]
    )
    for key in ("rmse_mid", "rmse_last", "rmse_flown_last"):
        out[key] = mean_ci(
            [
                None
                if getattr(a, key) is None or getattr(b, key) is None
                else getattr(a, key) - getattr(b, key)
                for a, b in zip(arm, base, strict=True)
            ]
        )
    out["rmse_last_minus_first"] = mean_ci(
        [None if a.rmse_last is None or a.rmse_first is None else a.rmse_last - a.rmse_first for a in arm]
    )
    return out


def format_ci(entry: MeanCI, digits: int = 2) -> str:
    mean, low, high = entry["mean"], entry["ci_low"], entry["ci_high"]
    if mean is None or low is None or high is None:  # mean_ci sets all three, or none
        return "-"
    half = (high - low) / 2 if entry["n"] > 1 else float("nan")
    return f"{mean:+.{digits}f} +- {half:.{digits}f}"


def baseline_options(opts: BenchOptions, baseline: str) -> BenchOptions:
    """The baseline arm's options: the same episodes, planner, detector and seeds; only the TTA differs."""
    import copy

    base = copy.deepcopy(opts)
    if baseline == "no-tta":
        base.tta = False
    else:
        base.tta = True
        base.extra["tta_mode"] = baseline
        if opts.extra.get("tta_mode") != baseline:  # the baseline mode's own default scope
            base.tta_scope = DEFAULT_SCOPE[baseline]
    return base


def arm_label(opts: BenchOptions) -> str:
    if not opts.tta:
        return "no TTA"
    mode = opts.extra.get("tta_mode", "onboard")
    return f"TTA {mode}" + (f" ({opts.tta_scope})" if mode != "habitat" else "")


def run_baseline(
    summary: dict[str, Any],
    rows: list[dict[str, Any]],
    opts: BenchOptions,
    args: argparse.Namespace,
    run_bench: RunBench,
    console: Console,
) -> None:
    """Fly the baseline arm on the same episodes; add its summary and the paired report to
    `summary` (keys baseline, paired), write its episodes to <json>.baseline.csv, print the table."""
    from dataclasses import fields
    from pathlib import Path

    from rich.table import Table

    from onboard.errors import UserError

    base_opts = baseline_options(opts, args.baseline)
    if base_opts.tta == opts.tta and (not opts.tta or base_opts.extra == opts.extra):
        raise UserError(f"--baseline {args.baseline} is the same arm as the run itself")
    base_summary, base_rows = run_bench(
        base_opts,
        args.episodes,
        args.workers,
        args.quiet,
        getattr(args, "backend", "local"),
        getattr(args, "address", None),
        Path(args.json) if args.json else None,  # its own journal, keyed by its options
        getattr(args, "resume", False),
    )
    names = [f.name for f in fields(EpisodeMetrics)]
    arm = [EpisodeMetrics(**{k: r[k] for k in names}) for r in rows]
    base = [EpisodeMetrics(**{k: r[k] for k in names}) for r in base_rows]
    report = paired_report(arm, base)
    report["arm"], report["baseline"] = arm_label(opts), arm_label(base_opts)
    summary["baseline"] = base_summary
    summary["paired"] = report
    if args.json:  # the baseline's episodes beside the arm's CSV
        import csv

        path = Path(args.json).with_suffix(".baseline.csv")
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(base_rows[0]))
            writer.writeheader()
            writer.writerows(base_rows)
    table = Table(
        title=f"paired: {report['arm']} - {report['baseline']}, {report['episodes']} episodes (95 % CI)"
    )
    cols = (
        "found_pct",
        "found_pct_bot5",
        "found_pct_bot2",
        "explored_pct",
        "rmse_last",
        "rmse_last_minus_first",
    )
    for k in ("", *cols):
        table.add_column(k.replace("_pct", " %").replace("_", " ") or "figure", justify="right")
    table.add_row("arm", *[_fmt(summary.get(k)) for k in cols[:4]], _fmt(summary.get("rmse_last")), "")
    table.add_row(
        "baseline", *[_fmt(base_summary.get(k)) for k in cols[:4]], _fmt(base_summary.get("rmse_last")), ""
    )
    table.add_row("difference", *[format_ci(report[k], 3 if k.startswith("rmse") else 2) for k in cols])
    console.print(table)


def _fmt(v: object) -> str:
    if v is None:
        return "-"
    return (
        f"{v:.3f}"
        if isinstance(v, float) and abs(v) < 1
        else (f"{v:.2f}" if isinstance(v, float) else str(v))
    )
