"""The live map: its state from the mission's records, its read-only HTTP API and token, a port in
use as one line (exit 2), and the page itself in a real headless chromium while a mission flies."""

from __future__ import annotations

import asyncio
import dataclasses
import json
import os
import shutil
import socket
import threading
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from onboard.config import LiveMapConfig, load_mission, load_profile
from onboard.core.grid import GeoGrid
from onboard.errors import UserError
from onboard.runtime.live_map import LiveMapServer, LiveMapState, serve_live_map
from tests.fakes.mission import BOUNDS, blob_map

from .chromium_cdp import Chromium, find_chromium

DOCS_IMG = Path(__file__).resolve().parents[2] / "docs" / "img" / "live_map.png"


def records_of_a_short_flight(grid: GeoGrid) -> list[dict]:
    lat, lon = grid.cell_to_latlon((12, 12))
    lat1, lon1 = grid.cell_to_latlon((12, 13))
    return [
        {
            "event": "mission_start",
            "t": 0.0,
            "name": "unit",
            "budget": 10,
            "planner": "is",
            "resumed_at_step": 0,
        },
        {"event": "step", "t": 1.0, "step": 0, "lat": lat, "lon": lon, "battery_pct": 99.0},
        {"event": "step", "t": 8.0, "step": 1, "lat": lat1, "lon": lon1, "battery_pct": 98.5},
        {"event": "detection", "t": 8.0, "step": 1, "lat": lat1, "lon": lon1, "confidence": 0.9},
        {
            "event": "tta_applied",
            "t": 9.0,
            "job": 0,
            "submitted_step": 1,
            "applied_step": 2,
            "staleness_steps": 1,
        },
        {
            "event": "safety_reaction",
            "t": 9.5,
            "reason": "low_battery",
            "detail": "battery 18.0 % below reserve 20 %",
        },
    ]


def test_state_follows_the_records_and_loads_each_applied_map_once_written(tmp_path):
    grid = GeoGrid(BOUNDS)
    (tmp_path / "maps").mkdir()
    np.save(tmp_path / "maps" / "map_0000.npy", blob_map())
    st = LiveMapState(grid, tmp_path, "unit", 10, (12, 12))
    recs = records_of_a_short_flight(grid)
    assert st.apply(recs[0]) and st.doc["map_version"] == 1 and st.doc["map_step"] == 0
    for rec in recs[1:4]:
        assert st.apply(rec)
    d = st.doc
    assert d["step"] == 1 and d["found"] == 1 and len(d["track"]) == 2 and d["vehicle"] == d["track"][-1]
    assert d["detections"][0]["xy"] == d["track"][1] and d["status"] == "searching"
    assert d["track"][0] == pytest.approx([12.5 / 24, 12.5 / 24], abs=0.01)  # x, y as fractions of the tile
    assert st.apply(recs[4]) and st.map_pending and d["map_version"] == 1  # announced, file not yet written
    assert not st.load_map()
    np.save(tmp_path / "maps" / "map_0002.npy", blob_map(centre=(3.0, 3.0)))
    assert st.load_map() and d["map_version"] == 2 and d["map_step"] == 2 and not st.map_pending
    assert st.map_png.startswith(b"\x89PNG")
    st.apply(recs[5])
    texts = [e["text"] for e in d["events"]]
    assert texts[0] == "start unit: 10 moves, is" and texts[1].startswith("target 1 at ")
    assert texts[-1] == "SAFETY low_battery: battery 18.0 % below reserve 20 %"  # whole: a page has room
    assert d["status"] == "safety reaction: low_battery"


def get(url: str) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=5) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read()


def test_server_is_read_only_and_a_token_guards_it(tmp_path):
    grid = GeoGrid(BOUNDS)
    rgb = np.full((512, 512, 3), 90, np.uint8)
    cfg = LiveMapConfig(enabled=True, host="127.0.0.1", port=0, token="s3cret-token")
    with LiveMapServer(cfg, grid, rgb, tmp_path, "unit", 10, (12, 12)) as server:
        base = f"http://127.0.0.1:{server.port}"
        assert server.url == f"{base}/?token=s3cret-token"
        assert get(f"{base}/")[0] == 403 and get(f"{base}/state?token=wrong")[0] == 403
        status, page = get(server.url)
        assert status == 200 and b"Search-TTA live map" in page
        assert get(f"{base}/tile.png?token=s3cret-token")[1].startswith(b"\x89PNG")
        for rec in records_of_a_short_flight(grid)[:3]:
            server(rec)  # the sink, as EventLog calls it
        for _ in range(100):
            state = json.loads(get(f"{base}/state?token=s3cret-token")[1])
            if state["step"] == 1:
                break
            threading.Event().wait(0.02)
        assert state["step"] == 1 and len(state["track"]) == 2
        req = urllib.request.Request(f"{base}/state?token=s3cret-token", data=b"{}", method="POST")
        with pytest.raises(urllib.error.HTTPError) as exc:
            urllib.request.urlopen(req, timeout=5)
        assert exc.value.code == 405  # nothing on the page or its API changes the mission
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", server.port), timeout=1).close()  # stopped: nobody listens
    assert server._thread is None


def test_a_port_in_use_is_one_line_naming_it(tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        server = LiveMapServer(
            LiveMapConfig(True, "127.0.0.1", port), GeoGrid(BOUNDS), None, tmp_path, "u", 5, (1, 1)
        )
        with pytest.raises(UserError, match=rf"^live_map: port {port} on 127.0.0.1 is in use"):
            server.start()
        assert server._thread is None


def test_run_with_the_live_map_port_in_use_exits_2_before_flying(tmp_path, capsys):
    from onboard.cli import main

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        rc = main(
            ["run", "--live-map", str(port), "--budget", "3", "--output", str(tmp_path / "out"), "--quiet"]
        )
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and f"port {port} on 127.0.0.1 is in use" in err[0]
    assert not (tmp_path / "out" / "events.jsonl").exists()  # nothing flown


@pytest.mark.skipif(
    find_chromium() is None,
    reason="chromium not installed (apt-get install -y chromium; .ci/run installs it)",
)
def test_page_in_headless_chromium_updates_as_the_demo_flies(tmp_path):
    """The bundled demo (compact model, reference-mode TTA every 8 steps, which applies every update)
    flies 30 moves on the simulated vehicle
    while chromium shows the page: it loads before the flight, shows every new step as it comes, the
    TTA maps and the end. The screenshot goes to tmp_path, and to docs/img/live_map.png with
    SEARCHTTA_DOCS_SCREENSHOTS=1."""
    from onboard.runtime.assemble import build_parts
    from onboard.runtime.cli import DEMO_MISSION_FILE
    from onboard.runtime.mission import MissionRunner
    from onboard.runtime.outputs import mission_summary

    cfg = load_mission(DEMO_MISSION_FILE)
    cfg = dataclasses.replace(
        cfg,
        budget=30,
        output_dir=tmp_path / "out",
        tta=dataclasses.replace(cfg.tta, period_steps=8, mode="reference"),
        live_map=LiveMapConfig(enabled=True, port=0),
    )
    parts = build_parts(cfg, load_profile(cfg.profile), speedup=20.0)
    server = serve_live_map(cfg, parts, cfg.output_dir)
    assert server in parts.sinks and server.url.startswith("http://127.0.0.1:")
    seen_steps: set[int] = set()

    async def main():
        browser = Chromium(tmp_path / "chromium-profile")
        try:
            await browser.open(server.url)
            await browser.wait_for(
                "document.body.dataset.updates >= 1", 30, "the first state over the websocket"
            )
            assert (
                await browser.eval("document.getElementById('status').textContent")
                == "waiting for the mission"
            )
            runner = MissionRunner(parts, cfg.output_dir)
            flight = asyncio.ensure_future(runner.run())
            while not flight.done():
                seen_steps.add(int(await browser.eval("document.body.dataset.step")))
                await asyncio.sleep(0.05)
            summary = mission_summary(flight.result())
            await browser.wait_for(
                "document.getElementById('status').textContent.startsWith('mission ended')",
                10,
                "the mission's end",
            )
            page = await browser.eval("""({step: document.getElementById('step').textContent,
                found: document.getElementById('found').textContent, shown: document.body.dataset.mapShown,
                version: document.body.dataset.mapVersion, events: document.getElementById('events').innerText})""")
            await browser.wait_for(
                f"document.body.dataset.mapShown == {page['version']}", 10, "the last map drawn"
            )
            # the vehicle marker (cyan) is drawn on the canvas where the state says the vehicle is
            x, y = json.loads(get(f"http://127.0.0.1:{server.port}/state")[1])["vehicle"]
            pixel = await browser.eval(f"""(() => {{ const c = document.getElementById('map');
                return Array.from(c.getContext('2d').getImageData({x} * c.width, {y} * c.height, 1, 1).data); }})()""")
            assert pixel[:3] == [0, 200, 255], pixel
            shot = await browser.screenshot(tmp_path / "live_map.png")
            return summary, page, shot
        finally:
            await browser.close()
            server.stop()

    summary, page, shot = asyncio.run(main())
    assert summary["end_reason"] == "budget_end" and summary["steps"] == 30
    assert page["step"] == "30 / 30" and page["found"] == str(summary["targets_detected"])
    assert len(seen_steps - {-1, 0}) >= 10, f"the page skipped most steps: saw {sorted(seen_steps)}"
    assert summary["tta_updates_applied"] >= 2 and int(page["version"]) == 1 + summary["tta_updates_applied"]
    assert "start demo: 30 moves, is" in page["events"] and "end budget_end: 30/30" in page["events"]
    assert shot.startswith(b"\x89PNG") and len(shot) > 50_000
    if os.environ.get("SEARCHTTA_DOCS_SCREENSHOTS") == "1":
        shutil.copyfile(tmp_path / "live_map.png", DOCS_IMG)
