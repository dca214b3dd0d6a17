"""Mission assembly: area sources (image + bounds, GeoTIFF through the optional rasterio extra)."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from onboard.errors import UserError
from onboard.runtime.assemble import read_geotiff, read_rgb


def test_read_rgb_checks_the_file(tmp_path):
    import cv2

    p = tmp_path / "a.png"
    img = np.zeros((40, 50, 3), np.uint8)
    img[..., 2] = 255  # red in BGR
    cv2.imwrite(str(p), img)
    rgb = read_rgb(p)
    assert rgb.shape == (40, 50, 3) and rgb[0, 0].tolist() == [255, 0, 0]
    (tmp_path / "bad.png").write_bytes(b"not an image")
    with pytest.raises(UserError, match="cannot read"):
        read_rgb(tmp_path / "bad.png")


def test_geotiff_in_utm_gives_wgs84_bounds(tmp_path):
    rasterio = pytest.importorskip("rasterio")
    from affine import Affine

    p = tmp_path / "area.tif"
    data = np.random.default_rng(0).integers(0, 255, size=(3, 64, 64), dtype=np.uint8)
    # 64 px at 40 m in UTM 56S (Sydney): a 2.56 km square
    with rasterio.open(
        p,
        "w",
        driver="GTiff",
        width=64,
        height=64,
        count=3,
        dtype="uint8",
        crs="EPSG:32756",
        transform=Affine(40, 0, 330000, 0, -40, 6260000),
    ) as ds:
        ds.write(data)
    rgb, bounds = read_geotiff(p)
    assert rgb.shape == (64, 64, 3) and np.array_equal(rgb[..., 0], data[0])
    assert -34.0 < bounds.min_lat < bounds.max_lat < -33.6 and 151.0 < bounds.min_lon < bounds.max_lon < 151.3


def test_geotiff_without_rasterio_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "rasterio", None)
    with pytest.raises(UserError, match=r"search-tta-onboard\[geotiff\]"):
        read_geotiff(tmp_path / "x.tif")


def test_raw_queries_go_through_the_query_encoder_bundle(tmp_path, monkeypatch):
    from onboard.config import parse_mission
    from onboard.errors import UserError as Err
    from onboard.runtime.assemble import load_query

    (tmp_path / "area.png").write_bytes(b"x")
    (tmp_path / "call.wav").write_bytes(b"RIFF")
    (tmp_path / "clap").mkdir()
    area = {"image": "area.png", "bounds": {"min_lat": 1, "max_lat": 1.02, "min_lon": 2, "max_lon": 2.02}}
    cfg = parse_mission({"area": area, "query": {"sound": "call.wav", "encoder": "clap"}}, "m.yaml", tmp_path)
    calls = []

    def fake_embed(bundle_dir, kind, value, **kw):
        calls.append((bundle_dir, kind, value))
        return np.full(512, 2.0)

    monkeypatch.setattr("onboard.vision.query_embed.embed_query", fake_embed)

    class Bundle:
        root = "compact"

        class manifest:
            embedding_dim = 512

    emb = load_query(cfg, None, Bundle())
    assert calls == [((tmp_path / "clap").resolve(), "sound", (tmp_path / "call.wav").resolve())]
    assert np.linalg.norm(emb) == pytest.approx(1.0)
    with pytest.raises(Err, match="query.encoder: only for image, text or sound"):
        parse_mission(
            {"area": area, "query": {"embedding": "call.wav", "encoder": "clap"}}, "m.yaml", tmp_path
        )


def test_build_tta_tells_accepted_rejected_and_reverted_updates_apart(monkeypatch):
    import onboard.vision.tta_onboard as tta_onboard
    from onboard.device_profile import load_profile
    from onboard.runtime.assemble import build_tta
    from onboard.runtime.tta_scheduler import Rejected, Reverted
    from onboard.vision.tta_onboard import UpdateRecord

    new_map = np.full((24, 24), 0.3)

    class Engine:  # what OnboardTTA hands back, one update per record
        def __init__(self):
            self.history: list[UpdateRecord] = []
            step, habitat = (
                UpdateRecord(4, False, "not_better", 0.3),
                UpdateRecord(4, False, "not_better", 0.6),
            )
            habitat.source = "habitat"
            habitat_back = UpdateRecord(5, True, "reverted", 0.7, source="habitat")
            self.plan = [
                ([UpdateRecord(1, True, "accepted", 2.5)], new_map),
                ([UpdateRecord(2, False, "not_better", 0.2)], None),
                ([UpdateRecord(3, True, "reverted", 0.4)], new_map),
                ([step, habitat], None),  # the step rejected, then its habitat fallback too
                ([step, habitat_back], new_map),  # round 8: the fallback's kept map gives way to the query's
            ]

        def update(self, samples, step):
            records, result = self.plan.pop(0)
            self.history.extend(records)
            return result

    monkeypatch.setattr(tta_onboard, "make_engine", lambda *a, **k: Engine())
    update = build_tta(None, np.zeros(4), load_profile("x86-cpu-2"))  # type: ignore[arg-type]
    accepted, rejected, reverted, both, habitat_reverted = (update([], s) for s in (1, 2, 3, 4, 5))
    assert accepted.flown is new_map and accepted.estimate is new_map  # NewMap: not an OnboardTTA, one map
    assert rejected == Rejected("not_better", {"gain_nats": 0.2})
    assert both == Rejected("not_better", {"gain_nats": 0.3, "habitat_gain_nats": 0.6})
    assert isinstance(reverted, Reverted) and reverted.planner_map is new_map
    assert reverted.detail == {"gain_nats": 0.4}
    assert isinstance(habitat_reverted, Reverted) and habitat_reverted.planner_map is new_map
    assert habitat_reverted.detail == {"gain_nats": 0.3, "habitat_gain_nats": 0.7}
