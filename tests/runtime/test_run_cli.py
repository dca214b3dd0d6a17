"""`searchtta run` end to end: SynthAVS scenario, a tiny random bundle of the real architecture,
the real TTA engine in its worker, SimVehicle; outputs and the loop-lag report."""

from __future__ import annotations

import json

import numpy as np
import pytest

from onboard.cli import main

from .tiny_bundle import make_tiny_bundle


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    return make_tiny_bundle(tmp_path_factory.mktemp("bundle") / "tiny")


def mission(tmp_path, bundle, budget=48, extra="", tta_mode="onboard"):
    p = tmp_path / "mission.yaml"
    p.write_text(
        f"name: e2e\nscenario: {{synthavs: {{split: out, index: 3}}}}\nmodel: {{bundle: {bundle}}}\n"
        f"budget: {budget}\ntta: {{period_steps: 8, mode: {tta_mode}}}\noutput_dir: {tmp_path / 'out'}\n{extra}"
    )
    return p


def test_run_end_to_end_applies_tta_and_reports_loop_lag(tmp_path, bundle, capsys):
    """The reference mode applies every update that passes the guard (the onboard mode may reject
    them all on a short random-weight mission: the next test)."""
    m = mission(tmp_path, bundle, tta_mode="reference")
    rc = main(["run", "--mission", str(m), "--quiet", "--speedup", "100", "--json", str(tmp_path / "s.json")])
    assert rc == 0
    out = tmp_path / "out"
    summary = json.loads((out / "summary.json").read_text())
    assert summary == json.loads((tmp_path / "s.json").read_text())
    assert summary["steps"] == 48 and summary["end_reason"] == "budget_end" and summary["tta"] is True
    assert summary["tta_submitted"] >= 3 and summary["tta_updates_applied"] >= 1
    assert summary["tta_updates_applied"] + summary["tta_fallbacks"] <= summary["tta_submitted"]
    assert summary["targets_total"] >= 3 and summary["found_pct"] is not None
    assert summary["rmse_first"] is not None  # the SynthAVS scenario has a ground-truth map
    assert 0 < summary["loop_lag_max_ms"] < 250  # generous: shared CI cores; the note reports it exactly
    assert summary["loop_lag_samples"] > 100
    ev = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    assert any(e["event"] == "tta_warmup" for e in ev)
    maps = sorted((out / "maps").glob("map_*.npy"))
    assert len(maps) == 1 + summary["tta_updates_applied"]
    assert not np.allclose(np.load(maps[0]), np.load(maps[-1]))  # the adapted map differs from the start
    for name in ("map_start.png", "map_end.png", "mission.gif", "mission.geojson"):
        assert (out / name).stat().st_size > 0
    assert "budget_end" in capsys.readouterr().out


def test_run_onboard_mode_says_why_it_kept_the_map(tmp_path, bundle):
    """The default onboard mode: each update is applied or rejected with its reason and gain; a
    rejected update writes no map and is not a fallback."""
    assert main(["run", "--mission", str(mission(tmp_path, bundle)), "--quiet", "--speedup", "100"]) == 0
    out = tmp_path / "out"
    summary = json.loads((out / "summary.json").read_text())
    ev = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    rejected = [e for e in ev if e["event"] == "tta_rejected"]
    assert summary["tta_rejected"] == len(rejected) and summary["tta_fallbacks"] == 0
    assert summary["tta_updates_applied"] + summary["tta_rejected"] == summary["tta_submitted"] >= 3
    for e in rejected:
        assert e["reason"] in ("not_better", "no_detections"), e
        assert e["reason"] == "no_detections" or e["gain_nats"] < 1.0
    assert len(list((out / "maps").glob("map_*.npy"))) == 1 + summary["tta_updates_applied"]


def test_run_refuses_to_clobber_an_unfinished_mission_and_resume_needs_one(tmp_path, bundle, capsys):
    m = mission(tmp_path, bundle, budget=8)
    assert main(["run", "--mission", str(m), "--quiet", "--resume"]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    out = tmp_path / "out"
    out.mkdir()
    (out / "checkpoint.json").write_text(json.dumps({"version": 1, "finished": False, "counts": [0, 0, 1]}))
    assert main(["run", "--mission", str(m), "--quiet"]) == 2
    assert "unfinished mission (step 2)" in capsys.readouterr().err
    assert main(["run", "--mission", str(m), "--quiet", "--fresh", "--speedup", "200"]) == 0
    assert main(["run", "--mission", str(m), "--quiet", "--resume"]) == 2
    assert "already finished" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ("query: {text: a red car}\n", "query: not allowed with scenario"),
        ("sim: {targets: [[1, 2]]}\n", "sim.targets: not allowed with scenario"),
    ],
)
def test_run_bad_inputs_exit_2_with_one_line(tmp_path, bundle, capsys, extra, message):
    assert main(["run", "--mission", str(mission(tmp_path, bundle, extra=extra)), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err


def test_query_encoders_not_in_the_bundle_give_a_clear_error(tmp_path, bundle, capsys):
    img = tmp_path / "area.png"
    import cv2

    cv2.imwrite(str(img), np.full((64, 64, 3), 120, np.uint8))
    (tmp_path / "bird.jpg").write_bytes(b"jpg")
    p = tmp_path / "m.yaml"
    p.write_text(
        f"area: {{image: area.png, bounds: {{min_lat: 1, max_lat: 1.02, min_lon: 2, max_lon: 2.02}}}}\n"
        f"query: {{image: bird.jpg}}\nmodel: {{bundle: {bundle}}}\nsim: {{targets: [[10, 10]]}}\n"
        f"output_dir: {tmp_path / 'o'}\n"
    )
    assert main(["run", "--mission", str(p), "--quiet"]) == 2
    assert "no image query encoder" in capsys.readouterr().err
    p.write_text(p.read_text().replace("image: bird.jpg", "name: target").replace("budget", "x"))
    assert main(["run", "--mission", str(p), "--quiet", "--budget", "6", "--speedup", "200"]) == 0
