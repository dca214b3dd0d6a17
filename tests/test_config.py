"""Mission and profile config: valid files load; malformed ones give one line naming the field."""

from __future__ import annotations

import copy
import dataclasses
import re
import typing
from pathlib import Path

import numpy as np
import pytest
import yaml

from onboard.cli import main
from onboard.config import (
    PLANNER_NAMES,
    CameraConfig,
    ConfigError,
    DetectionsConfig,
    FlightConfig,
    GcsConfig,
    LiveMapConfig,
    MissionConfig,
    SafetyConfig,
    ScenarioConfig,
    SimConfig,
    TTAConfig,
    load_mission,
    load_profile,
    parse_mission,
)
from onboard.config_yaml import _Section, field_rule, read_dataclass, rule
from onboard.core.grid import FRAME_PX, GRID_N
from onboard.core.sppp import TTA_MODES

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
        (("budget: 128", "budget: -3"), "budget: must be a positive integer, got -3"),
        (("budget: 128", "budget: many"), "budget: must be a positive integer, got 'many'"),
        (("planner: lawnmower", "planner: astar"), "planner: must be one of lawnmower, is, greedy"),
        (("altitude_m: 50", "altitude_m: 500"), "flight.altitude_m: must be <= safety.max_altitude_m"),
        (("speed_m_s: 8", "speed_m_s: .nan"), "flight.speed_m_s: must be a finite number"),
        (("min_lat: -33.81", "min_lat: -33.70"), "area.bounds.max_lat: need -90 <= min_lat < max_lat"),
        (("query.npy", "missing.npy"), "query.embedding: file not found"),
        (("tta: {period_steps: 10}", "tta: {period_step: 10}"), "tta.period_step: unknown key"),
        (("[300.5, 40]", "[300.5, 900]"), "sim.targets: must be a list of [row, col]"),
        (
            ("battery_reserve_pct: 25", "battery_reserve_pct: 120"),
            "safety.battery_reserve_pct: must be <= 100",
        ),
        (
            ("  embedding: query.npy", "  embedding: query.npy\n  text: a bird"),
            "query.embedding: give exactly one",
        ),
        (("flight: {altitude_m: 50, speed_m_s: 8}", "flight: [1, 2]"), "flight: must be a mapping"),
        (("name: field-test", "name: [unclosed"), "invalid YAML at line 2, column"),
    ],
)
def test_malformed_mission_gives_one_line_naming_the_field(mission_dir, change, message):
    old, new = change
    assert old in GOOD
    path = write(mission_dir, GOOD.replace(old, new))
    with pytest.raises(ConfigError) as info:
        load_mission(path)
    text = str(info.value)
    assert text.startswith(f"mission.yaml: {message}") and "\n" not in text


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


# --------------------------------------------------------------------------------------------
# Defaults and bounds live once, on the dataclass fields (config_yaml.read_dataclass reads them)
# --------------------------------------------------------------------------------------------
SECTIONS = {
    "flight": FlightConfig,
    "tta": TTAConfig,
    "safety": SafetyConfig,
    "detections": DetectionsConfig,
    "detections.camera": CameraConfig,
    "sim": SimConfig,
    "gcs": GcsConfig,
    "live_map": LiveMapConfig,
}
MINIMAL = {"scenario": {"synthavs": {}}}


def _with(path: str, key: str, value: object) -> dict:
    data = copy.deepcopy(MINIMAL)
    section = data
    for part in path.split("."):
        section = section.setdefault(part, {})
    section[key] = value
    return data


def _bounded_fields():
    """(section, key, rule, int or float) for every field with a bound."""
    for path, cls in SECTIONS.items():
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            r = field_rule(f)
            if any(b is not None for b in (r.gt, r.ge, r.le)):
                yield path, f.name, r, int if "int" in str(hints[f.name]) else float


def test_an_empty_mission_takes_every_default_from_the_dataclasses():
    cfg = parse_mission(MINIMAL, "m.yaml", Path("."))
    for path, cls in SECTIONS.items():
        section = cfg
        for part in path.split("."):
            section = getattr(section, part)
        assert section == cls(), path
    assert cfg.scenario == ScenarioConfig()
    defaults = MissionConfig(name="m", area=None, query=cfg.query, bundle=None)
    for name in ("planner", "budget", "seed", "profile", "start_cell", "gt_map"):
        assert getattr(cfg, name) == getattr(defaults, name), name


def parse_error(data: dict) -> str:
    with pytest.raises(ConfigError) as info:
        parse_mission(data, "m.yaml", Path("."))
    text = str(info.value)
    assert "\n" not in text
    return text


def test_bounds_from_field_metadata_are_enforced_with_one_line_naming_the_key():
    checked = 0
    for path, key, r, kind in _bounded_fields():
        where = f"m.yaml: {path}.{key}: must be "
        if r.gt is not None:  # the open bound itself is refused
            assert parse_error(_with(path, key, kind(r.gt))).startswith(where)
            checked += 1
        if r.ge is not None:  # the closed bound is allowed, just below it is not
            parse_mission(_with(path, key, kind(r.ge)), "m.yaml", Path("."))
            below = r.ge - 1 if kind is int else r.ge - 0.05
            text = parse_error(_with(path, key, below))
            assert text.startswith(where) and (kind is int or f"must be >= {r.ge}, got" in text), text
            checked += 1
        if r.le is not None:
            parse_mission(_with(path, key, kind(r.le)), "m.yaml", Path("."))
            text = parse_error(_with(path, key, kind(r.le) + 1))
            assert text.startswith(where) and (kind is int or f"must be <= {r.le}, got" in text), text
            checked += 1
    assert checked >= 30  # every bound of every section


@pytest.mark.parametrize(
    ("path", "key", "value", "message"),
    [
        ("detections", "udp_port", 70000, "detections.udp_port: must be a port number 1..65535, got 70000"),
        ("live_map", "port", 0, "live_map.port: must be a port number 1..65535, got 0"),
        ("tta", "period_steps", 0, "tta.period_steps: must be a positive integer, got 0"),
        ("scenario.synthavs", "index", -1, "scenario.synthavs.index: must be a non-negative integer, got -1"),
        ("scenario.synthavs", "seed", 1.5, "scenario.synthavs.seed: must be an integer, got 1.5"),
        ("live_map", "host", "example.org", "live_map.host: must be an IP address"),
        ("live_map", "token", "short", "live_map.token: must be at least 8 characters"),
        ("tta", "mode", "fast", f"tta.mode: must be one of {', '.join(TTA_MODES)}, got 'fast'"),
        ("gcs", "enabled", "yes", "gcs.enabled: must be true or false, got 'yes'"),
    ],
)
def test_integer_kinds_choices_and_checks_from_metadata(path, key, value, message):
    with pytest.raises(ConfigError) as info:
        parse_mission(_with(path, key, value), "m.yaml", Path("."))
    assert str(info.value).startswith(f"m.yaml: {message}") and "\n" not in str(info.value)


@pytest.mark.parametrize("mode", [m for m in TTA_MODES if m != "onboard"])
def test_a_flight_rule_with_a_mode_that_flies_its_own_map_is_refused(mode):
    data = {**MINIMAL, "tta": {"mode": mode, "flight": "estimate"}}
    with pytest.raises(ConfigError) as info:
        parse_mission(data, "m.yaml", Path("."))
    assert str(info.value) == (
        f"m.yaml: tta.flight: is the onboard mode's flight rule; tta.mode {mode} flies its own map (remove the key)"
    )
    assert parse_mission({**MINIMAL, "tta": {"mode": mode}}, "m.yaml", Path(".")).tta.mode == mode
    onboard = parse_mission(
        {**MINIMAL, "tta": {"mode": "onboard", "flight": "estimate"}}, "m.yaml", Path(".")
    )
    assert onboard.tta.flight == "estimate"


def test_planner_choices_are_the_planner_registry():
    from onboard.planners import PLANNERS

    assert tuple(PLANNERS) == PLANNER_NAMES
    planner = next(f for f in dataclasses.fields(MissionConfig) if f.name == "planner")
    assert field_rule(planner).choices == PLANNER_NAMES


def test_start_cell_and_targets_are_bounded_by_the_grid_constants():
    with pytest.raises(ConfigError, match=rf"start_cell: must lie in the {GRID_N}x{GRID_N} grid"):
        parse_mission({**MINIMAL, "start_cell": [0, GRID_N]}, "m.yaml", Path("."))
    assert parse_mission({**MINIMAL, "start_cell": [0, GRID_N - 1]}, "m.yaml", Path(".")).start_cell == (
        0,
        GRID_N - 1,
    )
    with pytest.raises(ConfigError, match=rf"sim.targets: .* in 0..{FRAME_PX - 1}$"):
        parse_mission(_with("sim", "targets", [[0, FRAME_PX]]), "m.yaml", Path("."))


def test_rule_and_read_dataclass_directly():
    @dataclasses.dataclass(frozen=True)
    class Demo:
        n: int = dataclasses.field(default=3, metadata=rule(ge=2, le=9))
        x: float | None = dataclasses.field(default=None, metadata=rule(gt=0))
        s: str = "a"

    s = _Section({"n": 9, "x": 0.5}, "d.yaml")
    assert read_dataclass(Demo, s, Path(".")) == Demo(n=9, x=0.5)
    assert s.used == {"n", "x", "s"}
    with pytest.raises(ConfigError, match=r"^d.yaml: n: must be an integer in 2..9, got 1$"):
        read_dataclass(Demo, _Section({"n": 1}, "d.yaml"), Path("."))
    with pytest.raises(ConfigError, match=r"^d.yaml: q: unknown key"):
        read_dataclass(Demo, _Section({"q": 1}, "d.yaml"), Path("."))
    with pytest.raises(ValueError, match="gt or ge"):
        rule(gt=0, ge=0)


def test_section_num_returns_a_float_or_none_as_asked():
    s = _Section({"a": 2, "b": None}, "d.yaml")
    assert s.num("a", 1.0) == 2.0 and isinstance(s.num("a", 1.0), float)
    assert s.num("b", 1.5) == 1.5 and s.num("b") is None
    with pytest.raises(ConfigError, match=r"^d.yaml: b: is required$"):
        s.num("b", required=True)


def test_the_documented_defaults_are_the_dataclass_defaults():
    """docs/mission.md's default column (where it is a literal) states what the parser gives."""
    doc = (Path(__file__).resolve().parents[1] / "docs" / "mission.md").read_text()
    keys = doc.split("## Keys", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| `([a-z_]+(?:\.[a-z_]+)*)` \| `([^`|]+)` \|", keys, re.MULTILINE)
    cfg = parse_mission(MINIMAL, "m.yaml", Path("."))
    checked = 0
    for key, default in rows:
        if key == "output_dir":  # runs/NAME: from the mission's name
            continue
        parts = key.split(".")
        if parts[:2] == ["scenario", "synthavs"]:
            parts = ["scenario", *parts[2:]]
        value = cfg
        for part in parts:
            value = getattr(value, part)
        assert value == yaml.safe_load(default), (
            f"docs/mission.md: {key}: documented {default}, parsed {value!r}"
        )
        checked += 1
    assert checked >= 40
