"""The ground station's view over real mavsdk 4.x: what sitl-lite receives from the companion
(STATUSTEXT, NAMED_VALUE_*, ONBOARD_COMPUTER_STATUS) when the runtime's GCS link rides on the
vehicle's MAVSDK connection - the rate limit on the wire, and a short mission flown with
`searchtta run` whose STATUSTEXT list is what the operator would read in QGroundControl."""

from __future__ import annotations

import asyncio
import json
import re
import threading
import time

import cv2
import numpy as np
import pytest

from onboard.config import GcsConfig
from onboard.core.grid import GeoBounds, GeoGrid, nearest_cell
from onboard.runtime.gcs_report import TEXT_WIDTH
from onboard.vehicle.mavsdk_gcs import MavsdkGcsLink
from onboard.vehicle.mavsdk_vehicle import MavsdkVehicle, MavsdkVehicleConfig
from onboard.vehicle.sitl_lite import PX4_SITL_HOME
from tests.runtime.tiny_bundle import make_tiny_bundle

pytestmark = [pytest.mark.mavlink, pytest.mark.timeout(120)]


def test_lines_reach_the_ground_station_at_the_rate_limit_and_the_end_line_on_disconnect(sitl_factory):
    sitl = sitl_factory()
    link = MavsdkGcsLink(GcsConfig(text_rate_hz=4.0, progress_period_s=0.2, computer_status_period_s=0.5))
    vehicle = MavsdkVehicle(
        MavsdkVehicleConfig(url=f"udpin://127.0.0.1:{sitl.target_port}", watchdog_timeout_s=None)
    )
    vehicle.companions.append(link)

    async def main():
        async with vehicle:
            link(
                {
                    "event": "mission_start",
                    "name": "wire",
                    "budget": 10,
                    "planner": "is",
                    "resumed_at_step": 0,
                }
            )
            for i in range(12):  # a burst of detections: none may be dropped, all wait their turn
                link({"event": "step", "step": i, "battery_pct": 90.0})
                link({"event": "detection", "step": i, "lat": 47.0 + i * 1e-4, "lon": 8.5, "confidence": 0.8})
            t0 = time.monotonic()
            while len(sitl.gcs_texts()) < 13 and time.monotonic() - t0 < 10:
                await asyncio.sleep(0.05)
            await asyncio.sleep(0.6)  # a progress period and a computer status after the last line

    asyncio.run(main())
    texts = sitl.gcs_texts(with_severity=True)
    assert texts[0] == ("NOTICE", "STTA start wire: 10 moves, is")
    assert [t for _, t in texts[1:13]] == [
        f"STTA target {i + 1} at {47.0 + i * 1e-4:.6f},8.500000 c0.80" for i in range(12)
    ]
    assert texts[13:] == [("NOTICE", "STTA end ?: 11/10, 12 found")]  # sent when the vehicle link closed
    walls = [t.wall for t in sitl.link.gcs.texts]
    # a burst of 5, then 4 a second: the 13th line no earlier than 2 s after the first
    assert walls[12] - walls[0] >= (13 - 5) / 4.0 - 0.1, walls
    assert all(len(t) <= TEXT_WIDTH for _, t in texts) and link.send_failures == 0
    named = sitl.named_values()
    assert (named["STTA_FOUND"], named["STTA_STEP"], named["STTA_BUDG"]) == (12, 11, 10)
    status = sitl.computer_status()
    assert status is not None and status["ram_total"] > status["ram_usage"] > 0
    assert 0 <= status["cpu_cores"][0] <= 100
    assert not [t.name for t in threading.enumerate() if t.name == "mavsdk-gcs"]  # the link's thread is gone


def test_a_short_mission_on_sitl_lite_as_the_ground_station_sees_it(tmp_path, sitl_factory):
    """`searchtta run` over MAVLink: a target at the start cell, then the battery drops below the
    reserve at step 3 (as the GCS's own progress value shows it): the safety reaction, the return
    and landing, and the end, each once, in order."""
    from onboard.cli import main

    lat0, lon0, _ = PX4_SITL_HOME
    half = 0.002  # a ~450 m box around PX4's home: short legs
    bounds = GeoBounds(lat0 - half, lat0 + half, lon0 - 1.5 * half, lon0 + 1.5 * half)
    grid = GeoGrid(bounds)
    start = nearest_cell(*grid.latlon_to_pixel(lat0, lon0))
    row, col = grid.cell_to_pixel(start)
    cv2.imwrite(str(tmp_path / "area.png"), np.random.default_rng(0).integers(0, 255, (96, 96, 3), np.uint8))
    bundle = make_tiny_bundle(tmp_path / "bundle")
    (tmp_path / "m.yaml").write_text(
        "name: gcs-demo\narea: {image: area.png, bounds: " + json.dumps(bounds.__dict__) + "}\n"
        f"query: {{name: target}}\nmodel: {{bundle: {bundle}}}\nplanner: greedy\nbudget: 8\n"
        f"start_cell: [{start[0]}, {start[1]}]\nflight: {{altitude_m: 15, speed_m_s: 10}}\n"
        f"sim: {{targets: [[{row}, {col}]]}}\noutput_dir: {tmp_path / 'out'}\n"
    )
    sitl = sitl_factory(speedup=5.0)
    stop = threading.Event()

    def drop_battery_at_step_3():
        while not stop.is_set():
            if sitl.named_values().get("STTA_STEP", 0) >= 3:
                sitl.set_battery(18.0)
                return
            time.sleep(0.02)

    dropper = threading.Thread(target=drop_battery_at_step_3)
    dropper.start()
    try:
        rc = main(
            [
                "run",
                "--mission",
                str(tmp_path / "m.yaml"),
                "--vehicle",
                f"udpin://127.0.0.1:{sitl.target_port}",
                "--speedup",
                "5",
                "--quiet",
            ]
        )
    finally:
        stop.set()
        dropper.join()
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert rc == 1 and summary["end_reason"] == "low_battery", summary["end_detail"]
    time.sleep(0.3)  # the last datagrams
    seen = sitl.gcs_texts(with_severity=True)
    tta = [t for _, t in seen if t.startswith("STTA TTA ")]
    assert len(tta) == summary["tta_updates_applied"] + summary["tta_fallbacks"]  # none dropped at this pace
    steps = summary["steps"]
    expected = [
        ("NOTICE", r"STTA start gcs-demo: 8 moves, greedy"),
        ("INFO", r"STTA takeoff to 15 m"),
        ("NOTICE", r"STTA target 1 at 47\.39\d{4},8\.54\d{4} c1\.00"),
        ("CRITICAL", r"STTA SAFETY low_battery: battery 1[78]\.\d % below"),
        ("CRITICAL", r"STTA \.\. reserve 20 %"),
        ("NOTICE", r"STTA returning to launch"),
        ("NOTICE", r"STTA landed \d+ m from home"),
        ("NOTICE", rf"STTA end low_battery: {steps}/8, 1 found"),
    ]
    rest = [(sev, t) for sev, t in seen if not t.startswith("STTA TTA ")]
    assert len(rest) == len(expected), seen
    for (sev, text), (want_sev, pattern) in zip(rest, expected, strict=True):
        assert sev == want_sev and re.fullmatch(pattern, text), (sev, text, seen)
    assert 3 <= steps < 8 and summary["targets_detected"] == 1
    named = sitl.named_values()
    assert (named["STTA_STEP"], named["STTA_BUDG"], named["STTA_FOUND"]) == (steps, 8, 1)
    assert sitl.computer_status() is not None
    print(
        "\nground station view (STATUSTEXT from the companion):\n"
        + "\n".join(f"  [{s}] {t}" for s, t in seen)
    )
