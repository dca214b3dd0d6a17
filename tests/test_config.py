"""Mission and profile config: valid files load; malformed ones give one line naming the field."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.cli import main
from onboard.config import ConfigError, load_mission, load_profile

GOOD = """\
name: field-test
area:
  image: area.png
  bounds: {min_lat: -33.81, max_lat: -33.79, min_lon: 151.19, max_lon: 151.21}
query:
  embedding: query.npy
planner: lawnmower
budget: 128
flight: {altitude_m: 50, speed_m_s: 8}
tta: {period_steps: 10}
safety: {battery_reserve_pct: 25}
sim:
  targets: [[100, 200], [300.5, 40]]
"""


@pytest.fixture
def mission_dir(tmp_path):
    (tmp_path / "area.png").write_bytes(b"x")
    np.save(tmp_path / "query.npy", np.zeros(512, np.float32))
    return tmp_path


def write(d, text):
    p = d / "mission.yaml"
    p.write_text(text)
    return p


def test_good_mission_loads_with_defaults_and_relative_paths(mission_dir):
    cfg = load_mission(write(mission_dir, GOOD))
    assert cfg.name == "field-test" and cfg.planner == "lawnmower" and cfg.budget == 128
    assert cfg.area.image == (mission_dir / "area.png").resolve()
    assert cfg.query.kind == "embedding" and cfg.query.path.name == "query.npy"
    assert cfg.flight.altitude_m == 50 and cfg.flight.arrival_radius_m == 3.0
    assert cfg.tta.period_steps == 10 and cfg.tta.deadline_s is None  # None: from the profile
    assert cfg.sim.targets == ((100.0, 200.0), (300.5, 40.0))
    assert cfg.profile == "cpu-default"


def test_scenario_mission_needs_no_area(mission_dir):
    cfg = load_mission(write(mission_dir, "scenario: {synthavs: {split: out, index: 2}}\nbudget: 16\n"))
    assert cfg.area is None and cfg.query.kind == "scenario" and cfg.scenario.index == 2


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (("budget: 128", "budget: -3"), "mission.yaml: budget: must be a positive integer, got -3"),
        (("budget: 128", "budget: many"), "mission.yaml: budget: must be a positive integer, got 'many'"),
        (("planner: lawnmower", "planner: astar"), "mission.yaml: planner: must be one of lawnmower, is, greedy"),
        (("altitude_m: 50", "altitude_m: 500"), "mission.yaml: flight.altitude_m: must be <= safety.max_altitude_m"),
        (("speed_m_s: 8", "speed_m_s: .nan"), "mission.yaml: flight.speed_m_s: must be a finite number"),
        (("min_lat: -33.81", "min_lat: -33.70"), "mission.yaml: area.bounds.max_lat: need -90 <= min_lat < max_lat"),
        (("query.npy", "missing.npy"), "mission.yaml: query.embedding: file not found"),
        (("tta: {period_steps: 10}", "tta: {period_step: 10}"), "mission.yaml: tta.period_step: unknown key"),
        (("[300.5, 40]", "[300.5, 900]"), "mission.yaml: sim.targets: must be a list of [row, col]"),
        (("battery_reserve_pct: 25", "battery_reserve_pct: 120"), "mission.yaml: safety.battery_reserve_pct: must be <= 100"),
        (("  embedding: query.npy", "  embedding: query.npy\n  text: a bird"), "mission.yaml: query.embedding: give exactly one"),
        (("flight: {altitude_m: 50, speed_m_s: 8}", "flight: [1, 2]"), "mission.yaml: flight: must be a mapping"),
        (("name: field-test", "name: [unclosed"), "mission.yaml: invalid YAML at line 2, column"),
    ],
)  # fmt: skip
def test_malformed_mission_gives_one_line_naming_the_field(mission_dir, change, message):
    old, new = change
    assert old in GOOD
    path = write(mission_dir, GOOD.replace(old, new))
    with pytest.raises(ConfigError) as info:
        load_mission(path)
    text = str(info.value)
    assert text.startswith(message) and "\n" not in text


def test_top_level_must_be_a_mapping(mission_dir):
    with pytest.raises(ConfigError, match=r"mission.yaml: \(top level\): must be a mapping"):
        load_mission(write(mission_dir, "- just\n- a list\n"))


def test_cli_exits_nonzero_with_one_line_on_a_malformed_mission(mission_dir, capsys):
    path = write(mission_dir, GOOD.replace("budget: 128", "budget: -3"))
    assert main(["run", "--mission", str(path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "searchtta run: error: mission.yaml: budget: must be a positive integer, got -3"
    assert main(["run", "--mission", str(mission_dir / "nope.yaml")]) == 2


def test_default_profile_and_bad_profiles(tmp_path):
    p = load_profile("cpu-default")
    assert (
        p.execution_provider == "CPUExecutionProvider" and p.tta.period_steps == 20 and p.tta.deadline_s > 0
    )
    assert p.expected_latency_s["tta_update"] > 0 and p.latency_source
    with pytest.raises(ConfigError, match="unknown device profile 'orin-xyz'"):
        load_profile("orin-xyz")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\ntta: {deadline_s: 0}\n")
    with pytest.raises(ConfigError, match=r"^bad.yaml: tta.deadline_s: must be > 0.0, got 0$"):
        load_profile(bad)
