"""What `searchtta run` leaves behind: a directory holding a mission is never overwritten silently,
track.csv has a header, a run that never flew lists only what it wrote, a detector port in use is
a one-line error, and the drawn outputs carry a header and a legend (the demo GIF under 2 MB)."""

from __future__ import annotations

import asyncio
import json
import socket

import numpy as np
import pytest

from onboard.cli import main
from onboard.errors import UserError
from onboard.perception.udp_source import UdpDetectionSource
from onboard.runtime import map_render
from onboard.runtime.cli import TRACK_HEADER, _report
from onboard.runtime.map_render import HEADER_PX, PANEL_PX, FrameInfo, FrameRenderer, map_version_words
from onboard.runtime.mission import MissionRunner, read_track
from onboard.runtime.outputs import mission_summary, write_outputs
from tests.fakes.mission import make_parts, mission_cfg

from .tiny_bundle import make_tiny_bundle


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    return make_tiny_bundle(tmp_path_factory.mktemp("bundle") / "tiny")


def mission(tmp_path, bundle, extra=""):
    p = tmp_path / "mission.yaml"
    p.write_text(
        f"name: out\nscenario: {{synthavs: {{split: out, index: 3}}}}\nmodel: {{bundle: {bundle}}}\n"
        f"budget: 6\ntta: {{enabled: false}}\noutput_dir: {tmp_path / 'out'}\n{extra}"
    )
    return p


def test_a_finished_mission_is_not_overwritten_without_fresh(tmp_path, bundle, capsys):
    m = str(mission(tmp_path, bundle))
    assert main(["run", "--mission", m, "--quiet", "--speedup", "500"]) == 0
    out = tmp_path / "out"
    first = (out / "summary.json").read_text()
    capsys.readouterr()
    assert main(["run", "--mission", m, "--quiet", "--speedup", "500"]) == 2
    err = capsys.readouterr().err.strip()
    assert "holds a finished mission (budget_end at step 6)" in err and "--fresh" in err and "\n" not in err
    assert (out / "summary.json").read_text() == first  # untouched
    assert main(["run", "--mission", m, "--quiet", "--speedup", "500", "--fresh"]) == 0
    lines = (out / "track.csv").read_text().splitlines()
    assert lines[0] == TRACK_HEADER == "t_s,lat,lon,rel_alt_m"
    assert len(read_track(out / "track.csv")) == len(lines) - 1 > 5  # the header is the only non-row
    assert lines.count(TRACK_HEADER) == 1  # the fresh run did not append to the old track


def test_a_run_that_never_flew_lists_only_the_files_it_wrote(tmp_path, capsys):
    cfg = mission_cfg(tmp_path)
    runner = MissionRunner(make_parts(cfg), cfg.output_dir)
    runner.vehicle.set_battery(0.0)  # the vehicle never reports ready: ends before the first step
    result = asyncio.run(runner.run())
    summary = mission_summary(result)
    assert summary["steps"] == 0 and not runner.counts
    paths = write_outputs(result, summary)
    assert set(paths) == {"summary", "events"} and all(p.exists() for p in paths.values())
    for name in ("map_start.png", "map_end.png", "mission.gif", "mission.geojson"):
        assert not (cfg.output_dir / name).exists()
    _report({**summary, "startup_s": 0.0, "outputs_s": 0.0, "total_wall_s": 0.0}, paths)
    table = capsys.readouterr().out
    rows = [line.split("│")[1].strip() for line in table.splitlines() if line.count("│") == 3]
    assert "summary" in rows and "events" in rows
    assert not {"map_start", "map_end", "gif", "geojson"} & set(rows)


def test_detector_port_in_use_is_exit_2_naming_the_port(tmp_path, bundle, capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        m = mission(tmp_path, bundle, f"detections: {{source: udp, udp_port: {port}}}\n")
        assert main(["run", "--mission", str(m), "--quiet", "--speedup", "500"]) == 2
    err = capsys.readouterr().err.strip()
    assert f"UDP port {port} on 127.0.0.1 is already in use" in err and "detections.udp_port" in err
    assert "\n" not in err
    assert not (tmp_path / "out" / "checkpoint.json").exists()  # refused before the mission began


def test_udp_source_bind_holds_the_port_for_start_and_close_releases_it():
    src = UdpDetectionSource(port=0, camera=None)
    src.bind()
    port = src.port
    assert port > 0
    other = UdpDetectionSource(port=port, camera=None)
    with pytest.raises(UserError, match=f"UDP port {port} on 127.0.0.1 is already in use"):
        other.bind()

    async def run():
        async with src:
            assert src.port == port  # start used the bound socket
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.sendto(b"garbage\n", ("127.0.0.1", port))
            for _ in range(200):
                if src.stats.garbage:
                    break
                await asyncio.sleep(0.01)

    asyncio.run(run())
    assert src.stats.garbage == 1
    other.bind()  # stop() released the port
    other.close()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))  # close() released it too


def test_map_version_in_words():
    assert map_version_words([0, 20, 45], 0) == "initial map"
    assert map_version_words([0, 20, 45], 45) == "TTA map 2 (applied at step 45)"


def _colour_present(img: np.ndarray, rgb) -> bool:
    return bool(np.all(img == np.array(rgb, np.uint8), axis=-1).any())


def test_frame_has_header_legend_and_every_symbol():
    renderer = FrameRenderer(512, "m", "is", None, has_ground_truth=True)
    info = FrameInfo(
        step=3,
        budget=10,
        map_words="initial map",
        track_px=np.array([[40, 40], [80, 40]], np.int32),
        detections_px=[(200, 200)],
        targets_px=[(300, 300, True), (400, 100, False)],
    )
    img = renderer.frame(np.zeros((24, 24)), info)
    assert img.shape == (HEADER_PX + 512, 512 + PANEL_PX, 3)
    header, panel, body = img[:HEADER_PX], img[HEADER_PX:, 512:], img[HEADER_PX:, :512]
    assert (header != map_render.DARK).any(axis=-1).sum() > 500  # text drawn
    scale = map_render.colour_map(np.array([[0.0, 1.0]]))[0]
    for colour in (
        *scale,
        map_render.START,
        map_render.VEHICLE,
        map_render.DETECTION,
        map_render.TARGET_FOUND,
        map_render.TARGET_MISSED,
    ):
        assert _colour_present(panel, colour), colour  # the legend shows it ...
    for colour in (
        map_render.START,
        map_render.VEHICLE,
        map_render.DETECTION,
        map_render.TARGET_FOUND,
        map_render.TARGET_MISSED,
        map_render.TRACK,
    ):
        assert _colour_present(body, colour), colour  # ... and so does the map
    no_gt = FrameRenderer(512, "m", "is", None, has_ground_truth=False).frame(
        np.zeros((24, 24)), FrameInfo(3, 10, "initial map", info.track_px, [], [])
    )
    assert not _colour_present(no_gt[HEADER_PX:, 512:], map_render.TARGET_FOUND)  # no true targets to explain


def test_demo_outputs_have_legend_and_the_gif_stays_under_2_mb(tmp_path, capsys):
    from PIL import Image, ImageSequence

    out = tmp_path / "demo"
    rc = main(["run", "--quiet", "--speedup", "1000", "--output", str(out)])
    assert rc == 0, capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert (out / "mission.gif").stat().st_size < 2_000_000
    with Image.open(out / "mission.gif") as gif:
        frames = [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(gif)]
    png = np.asarray(Image.open(out / "map_end.png").convert("RGB"))
    assert frames[-1].shape == png.shape == (HEADER_PX + 512, 512 + PANEL_PX, 3)
    assert len(frames) >= min(48, summary["steps"] + 1)
    for colour in (map_render.VEHICLE, map_render.DETECTION, map_render.START):  # exact in the GIF palette
        assert _colour_present(frames[-1], colour) and _colour_present(png, colour)
    assert np.abs(frames[-1].astype(int) - png.astype(int)).mean() < 8  # the GIF's last frame is the end map
