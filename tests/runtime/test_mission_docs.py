"""docs/mission.md matches the tool: every key the parser takes is documented (and nothing else),
and the "your own area" example (text query through BioCLIP) runs as written."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from onboard import config_yaml
from onboard.cli import main
from onboard.config import QUERY_KINDS, parse_mission

from .tiny_bundle import make_tiny_bundle
from .tiny_query_bundle import make_tiny_bioclip_bundle

DOC = Path(__file__).resolve().parents[2] / "docs" / "mission.md"
KEY_ROW = re.compile(r"^\|\s*`([a-z_]+(?:\.[a-z_]+)*)`\s*\|", re.MULTILINE)


def documented_keys() -> list[str]:
    keys_section = DOC.read_text().split("## Keys", 1)[1].split("\n## ", 1)[0]
    return KEY_ROW.findall(keys_section)


def parsed_keys(monkeypatch, missions: list[dict], base: Path) -> set[str]:
    """Every dotted key the parser reads, recorded as each section checks for unknown keys."""
    seen: set[str] = set()
    original = config_yaml._Section.check_unknown

    def recording(self):
        seen.update(self.prefix + k for k in self.used)
        return original(self)

    monkeypatch.setattr(config_yaml._Section, "check_unknown", recording)
    for data in missions:
        parse_mission(data, "mission.yaml", base)
    return {k for k in seen if not any(other.startswith(k + ".") for other in seen)}  # leaves only


def test_every_parsed_key_is_documented_and_every_documented_key_is_parsed(tmp_path, monkeypatch):
    for name in ("area.png", "q.npy", "photo.jpg", "call.wav"):
        (tmp_path / name).write_bytes(b"x")
    (tmp_path / "bundle").mkdir()
    area = {"image": "area.png", "bounds": {"min_lat": 1, "max_lat": 1.02, "min_lon": 2, "max_lon": 2.02}}
    queries = [
        {"embedding": "q.npy"},
        {"name": "target"},
        {"image": "photo.jpg", "encoder": "bundle"},
        {"text": "Animalia", "encoder": "bundle"},
        {"sound": "call.wav", "encoder": "bundle"},
    ]
    assert {next(iter(q)) for q in queries} == set(QUERY_KINDS)  # one mission per query kind
    missions = [{"scenario": {"synthavs": {"split": "in"}}}] + [{"area": area, "query": q} for q in queries]
    documented = documented_keys()
    assert len(documented) == len(set(documented)), "a key is documented twice"
    parsed = parsed_keys(monkeypatch, missions, tmp_path)
    assert sorted(parsed - set(documented)) == [], "parsed but not in docs/mission.md"
    assert sorted(set(documented) - parsed) == [], "in docs/mission.md but not parsed"


def test_a_misspelt_key_is_refused_with_its_name():
    with pytest.raises(config_yaml.ConfigError, match=r"flight\.altitud_m: unknown key"):
        parse_mission({"scenario": {"synthavs": {}}, "flight": {"altitud_m": 50}}, "m.yaml", Path("."))


def yaml_block_after(heading: str) -> str:
    text = DOC.read_text().split(heading, 1)[1]
    return re.search(r"```yaml\n(.*?)```", text, re.DOTALL).group(1)


def test_own_area_text_query_example_runs_as_written(tmp_path, monkeypatch, capsys):
    """The docs' mission file verbatim, with a random-weight BioCLIP-architecture query bundle and a
    random satellite bundle at the paths it names: the text query is embedded through the bundle's
    text tower and flown; output_dir resolves against the current folder, as documented."""
    folder = tmp_path / "mission"
    folder.mkdir()
    mission = folder / "lake-shore.yaml"
    mission.write_text(yaml_block_after("## Your own area"))
    rng = np.random.default_rng(0)
    cv2.imwrite(str(folder / "area.png"), rng.integers(0, 256, (600, 600, 3), dtype=np.uint8))
    make_tiny_bundle(folder / "bundles" / "sat")
    make_tiny_bioclip_bundle(folder / "bundles" / "bioclip", embed_dim=512)
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    assert main(["run", "--mission", str(mission), "--quiet", "--speedup", "400"]) == 0
    out = cwd / "runs" / "lake-shore"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mission"] == "lake-shore" and summary["end_reason"] == "budget_end"
    assert summary["steps"] == 64 and summary["targets_total"] == 3
    start = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()][0]
    assert start["event"] == "mission_start"
    # the flown initial map is the one the text embedding gives, not any other text's
    from onboard.config import load_mission
    from onboard.runtime.assemble import load_scenario
    from onboard.vision.bundle import load_bundle
    from onboard.vision.encoder import SatelliteEncoder
    from onboard.vision.query_embed import embed_query

    text = "Animalia Chordata Aves Coraciiformes Alcedinidae Alcedo atthis"
    assert f'text: "{text}"' in mission.read_text()
    encoder = SatelliteEncoder(load_bundle(folder / "bundles" / "sat"))
    encoder.encode(load_scenario(load_mission(mission)).rgb)

    def initial_map(query: str) -> np.ndarray:
        emb = embed_query(folder / "bundles" / "bioclip", "text", query)
        return encoder.score_map(emb / np.linalg.norm(emb)).planner

    flown = np.load(out / "maps" / "map_0000.npy")
    np.testing.assert_allclose(flown, initial_map(text), atol=1e-6)
    assert np.abs(flown - initial_map("Plantae Tracheophyta Magnoliopsida")).max() > 1e-3
    assert "detector_garbage_lines" in capsys.readouterr().out
    shutil.rmtree(out)
