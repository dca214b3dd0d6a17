"""Paired comparison of two bench arms (onboard/bench/paired.py, `searchtta bench --baseline`)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from onboard.bench.paired import baseline_options, bottom_indices, mean_ci, paired_report
from onboard.bench.suites import BenchOptions
from onboard.cli import main
from onboard.core.metrics import EpisodeMetrics


def _ep(found_frac: float, quality: float | None, rmse_last: float | None = 0.3) -> EpisodeMetrics:
    fields = {f.name: None for f in dataclasses.fields(EpisodeMetrics)}
    fields.update(
        found=0,
        total=10,
        found_frac=found_frac,
        map_quality=quality,
        explored_frac=0.4,
        rmse_first=0.3,
        rmse_mid=0.3,
        rmse_last=rmse_last,
    )
    return EpisodeMetrics(**fields)


def test_mean_ci_is_the_normal_interval_of_the_differences():
    d = [1.0, 2.0, 3.0, 4.0, np.nan, None]
    ci = mean_ci(d)
    half = 1.959964 * np.std([1, 2, 3, 4], ddof=1) / 2
    assert ci["n"] == 4 and ci["mean"] == pytest.approx(2.5)
    assert ci["ci_low"] == pytest.approx(2.5 - half) and ci["ci_high"] == pytest.approx(2.5 + half)
    assert ci["higher"] == 4 and ci["lower"] == 0
    assert mean_ci([])["mean"] is None


def test_bottom_indices_pick_the_worst_initial_maps_and_skip_nan():
    q = np.array([0.5, np.nan, 0.1, 0.9, 0.2, 0.3, 0.8, 0.7, 0.6, 0.4])
    assert bottom_indices(q, 0.2).tolist() == [2, 4]
    assert bottom_indices(q, 0.01).tolist() == [2]  # at least one


def test_paired_report_differences_per_figure():
    base = [_ep(0.5, q) for q in (0.1, 0.2, 0.3, 0.4)]
    arm = [_ep(f, q, rmse_last=0.25) for f, q in zip((0.6, 0.5, 0.7, 0.4), (0.1, 0.2, 0.3, 0.4), strict=True)]
    r = paired_report(arm, base)
    assert r["found_pct"]["mean"] == pytest.approx(5.0)  # +10, 0, +20, -10 points
    assert r["found_pct_bot5"]["n"] == 1 and r["found_pct_bot5"]["mean"] == pytest.approx(10.0)
    assert r["rmse_last"]["mean"] == pytest.approx(-0.05) and r["rmse_last"]["lower"] == 4
    assert r["rmse_last_minus_first"]["mean"] == pytest.approx(-0.05)
    assert r["rmse_flown_last"]["n"] == 0  # no flown-map RMSE recorded: no difference made up


def test_the_flown_maps_rmse_is_paired_beside_the_estimates():
    """The union flight rule: rmse_last scores the estimate, rmse_flown_last the map flown."""
    base = [dataclasses.replace(_ep(0.5, q), rmse_flown_last=0.3) for q in (0.1, 0.2, 0.3)]
    arm = [dataclasses.replace(_ep(0.5, q, rmse_last=0.25), rmse_flown_last=0.32) for q in (0.1, 0.2, 0.3)]
    r = paired_report(arm, base)
    assert r["rmse_last"]["mean"] == pytest.approx(-0.05)
    assert r["rmse_flown_last"]["mean"] == pytest.approx(0.02) and r["rmse_flown_last"]["higher"] == 3


def test_paired_report_refuses_arms_that_are_not_the_same_episodes():
    with pytest.raises(ValueError, match="same episodes"):
        paired_report([_ep(0.5, 0.1)], [_ep(0.5, 0.1), _ep(0.5, 0.2)])
    with pytest.raises(ValueError, match="different initial maps"):
        paired_report([_ep(0.5, 0.1)], [_ep(0.5, 0.2)])


def test_baseline_options_change_only_the_tta_arm():
    opts = BenchOptions(
        "synth", "out", "is", 256, seed=7, tta=True, extra={"tta_mode": "onboard", "lr_scale": None}
    )
    none = baseline_options(opts, "no-tta")
    assert not none.tta and none.seed == 7 and none.planner == "is" and opts.tta  # the run's own options kept
    ref = baseline_options(opts, "reference")
    assert ref.tta and ref.extra["tta_mode"] == "reference" and ref.tta_scope == "full"


def test_cli_baseline_flies_both_arms_on_the_same_episodes(tmp_path, capsys):
    out = tmp_path / "b.json"
    rc = main(
        [
            "bench",
            "--suite",
            "synth",
            "--split",
            "out",
            "--planner",
            "is",
            "--budget",
            "40",
            "--episodes",
            "4",
            "--workers",
            "1",
            "--tta",
            "--baseline",
            "no-tta",
            "--quiet",
            "--json",
            str(out),
        ]
    )
    assert rc == 0
    summary = json.loads(out.read_text())
    p = summary["paired"]
    assert p["episodes"] == 4 and p["arm"] == "TTA onboard (mlp)" and p["baseline"] == "no TTA"
    assert summary["baseline"]["tta"] is False and summary["tta"] is True
    assert summary["tta_flight"] == "union" and "tta_flight" not in summary["baseline"]
    arm_rows = (tmp_path / "b.csv").read_text().splitlines()
    base_rows = (tmp_path / "b.baseline.csv").read_text().splitlines()
    assert len(arm_rows) == len(base_rows) == 5 and arm_rows[0] == base_rows[0]
    expected = summary["found_pct"] - summary["baseline"]["found_pct"]
    assert math.isclose(p["found_pct"]["mean"], expected, abs_tol=1e-9)
    assert "paired: TTA onboard (mlp) - no TTA, 4 episodes" in capsys.readouterr().out


def test_cli_tta_flight_estimate_flies_the_estimate(tmp_path):
    """--tta-flight estimate: the planner flies the adapted map, so the map flown at the end is the
    estimate the RMSE columns score; under the default union rule it is another map (episode 0 of
    world seed 7000, out, B = 256 keeps an update whose union differs). The summary names the rule."""
    import csv

    argv = ["bench", "--suite", "synth", "--split", "out", "--planner", "is", "--budget", "256"]
    argv += ["--seed", "7000", "--episodes", "1", "--workers", "1", "--tta", "--quiet"]
    figures = {}
    for rule in ("union", "estimate"):
        out = tmp_path / f"{rule}.json"
        assert main([*argv, "--tta-flight", rule, "--json", str(out)]) == 0
        assert json.loads(out.read_text())["tta_flight"] == rule
        with (tmp_path / f"{rule}.csv").open() as f:
            (row,) = csv.DictReader(f)
        figures[rule] = float(row["rmse_last"]), float(row["rmse_flown_last"])
    assert figures["estimate"][0] == figures["estimate"][1]
    assert figures["union"][0] != figures["union"][1]


def test_cli_baseline_equal_to_the_run_is_refused(capsys):
    rc = main(
        [
            "bench",
            "--suite",
            "synth",
            "--planner",
            "is",
            "--budget",
            "10",
            "--episodes",
            "1",
            "--workers",
            "1",
            "--baseline",
            "no-tta",
            "--quiet",
        ]
    )
    assert rc == 2 and "same arm as the run itself" in capsys.readouterr().err
