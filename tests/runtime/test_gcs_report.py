"""What the ground station is told: the words for each record, lines that fit one STATUSTEXT, the
rate limit (what may be dropped and what never), the end line when the link closes first, and the
companion computer's status fields read from a fake /proc and /sys."""

from __future__ import annotations

import pytest

from onboard.runtime.board_status import I8_UNUSED, U8_UNUSED, BoardStatus, summary_line
from onboard.runtime.gcs_report import TEXT_WIDTH, GcsLine, GcsReport, TextQueue, split_text

FLIGHT = [
    {"event": "mission_start", "name": "lake-shore", "budget": 64, "planner": "is", "resumed_at_step": 0},
    {"event": "takeoff", "altitude_m": 60.0},
    {"event": "step", "step": 1, "battery_pct": 97.0},
    {"event": "detection", "step": 1, "lat": 47.3811234, "lon": -122.1234567, "confidence": 0.914},
    {"event": "tta_submitted", "job": 0, "step": 1},
    {"event": "tta_applied", "job": 0, "submitted_step": 1, "applied_step": 3},
    {"event": "tta_fallback", "job": 1, "step": 8, "reason": "deadline"},
    {"event": "step", "step": 9, "battery_pct": 19.0},
    {"event": "safety", "reason": "low_battery", "detail": "battery 19.0 % below reserve 20 %"},
    {
        "event": "safety_reaction",
        "reason": "low_battery",
        "step": 9,
        "detail": "battery 19.0 % below reserve 20 % (the vehicle reports 19.0 % of a 25-minute battery)",
    },
    {"event": "return_to_launch"},
    {"event": "landed", "lat": 47.38, "lon": -122.12, "home_distance_m": 1.4},
    {"event": "mission_end", "reason": "low_battery", "steps": 9},
]


def test_each_record_in_words_every_line_fits_one_statustext():
    r = GcsReport(text_rate_hz=100.0, burst=100)
    said = [(line.severity, line.text) for rec in FLIGHT for line in r.observe(rec, 0.0)]
    assert said == [
        ("NOTICE", "STTA start lake-shore: 64 moves, is"),
        ("INFO", "STTA takeoff to 60 m"),
        ("NOTICE", "STTA target 1 at 47.381123,-122.123457 c0.91"),
        ("INFO", "STTA TTA map 1 applied, step 3"),
        ("NOTICE", "STTA TTA fallback (deadline) step 8: map kept"),
        ("CRITICAL", "STTA SAFETY low_battery: battery 19.0 % below"),
        ("CRITICAL", "STTA .. reserve 20 % (the vehicle reports 19.0 %"),
        ("CRITICAL", "STTA .. of a 25-minute battery)"),
        ("NOTICE", "STTA returning to launch"),
        ("NOTICE", "STTA landed 1 m from home"),
        ("NOTICE", "STTA end low_battery: 9/64, 1 found"),
    ]
    assert all(len(text) <= TEXT_WIDTH for _, text in said)
    assert r.progress.values() == {
        "STTA_STEP": 9,
        "STTA_BUDG": 64,
        "STTA_FOUND": 1,
        "STTA_TTA": 1,
        "STTA_TTAFB": 1,
        "STTA_PCT": 14.1,
    }
    assert all(len(name) <= 10 for name in r.progress.values())  # NAMED_VALUE names are char[10]


def test_split_text_between_words_and_cut_after_three_lines():
    assert split_text("short") == ["short"]
    lines = split_text("word " * 60)
    assert len(lines) == 3 and all(len(x) <= TEXT_WIDTH for x in lines) and lines[-1].endswith("...")
    assert lines[1].startswith("STTA .. word")
    assert split_text("x" * 60) == ["x" * 49, "STTA .. " + "x" * 11]  # one long word is cut


def test_the_end_line_goes_when_the_link_closes_and_is_not_repeated():
    r = GcsReport(text_rate_hz=100.0, burst=100)
    for rec in FLIGHT[:4]:
        r.observe(rec, 0.0)
    r.observe({"event": "budget_end", "steps": 1}, 0.0)
    assert [x.text for x in r.closing(0.0)] == ["STTA end budget_end: 1/64, 1 found"]
    assert r.closing(0.0) == [] and r.observe({"event": "mission_end", "reason": "budget_end"}, 0.0) == []
    assert GcsReport(1.0).closing(0.0) == []  # nothing started: nothing to end


def test_budget_capped_by_the_battery_is_the_budget_shown():
    r = GcsReport(text_rate_hz=100.0, burst=100)
    r.observe(FLIGHT[0], 0.0)
    assert [x.text for x in r.observe({"event": "budget_capped", "budget": 40}, 0.0)] == [
        "STTA budget capped to 40 moves (battery)"
    ]
    assert r.progress.values()["STTA_BUDG"] == 40


def test_rate_limit_releases_a_burst_then_the_sustained_rate():
    q = TextQueue(rate_hz=2.0, burst=3, max_pending=100)
    for i in range(8):
        q.push(GcsLine("INFO", f"line {i}"), 0.0)
    assert [x.text for x in q.due(0.0)] == ["line 0", "line 1", "line 2"]
    assert q.due(0.4) == []  # 0.8 of a token
    assert [x.text for x in q.due(0.5)] == ["line 3"]
    assert [x.text for x in q.due(2.0)] == ["line 4", "line 5", "line 6"]  # 3 tokens at most (the burst)
    assert [x.text for x in q.due(100.0)] == ["line 7"]


def test_a_backed_up_queue_drops_tta_news_never_mission_or_safety_lines_and_says_so():
    q = TextQueue(rate_hz=1.0, burst=1, max_pending=4)
    q.push(GcsLine("NOTICE", "target 1"), 0.0)
    for i in range(6):
        q.push(GcsLine("INFO", f"tta {i}", keep=False), 0.0)
    q.push(GcsLine("CRITICAL", "SAFETY"), 0.0)
    q.push(GcsLine("NOTICE", "target 2"), 0.0)
    assert q.dropped == 5
    out = [x.text for t in range(10) for x in q.due(float(t))]
    assert out == [
        "target 1",
        "tta 5",
        "SAFETY",
        "target 2",
        "STTA 5 lines dropped (rate limit)",
    ]  # newest TTA kept
    q.push(GcsLine("INFO", "tta 9", keep=False), 20.0)
    q.push(GcsLine("NOTICE", "end"), 20.0)
    assert [x.text for x in q.drain()] == ["end"]  # closing: the kept lines, regardless of the rate


def test_rate_must_be_positive():
    with pytest.raises(ValueError, match="rate_hz"):
        TextQueue(0.0)


# ----- the companion computer's status (ONBOARD_COMPUTER_STATUS) -----
def fake_board(root, jiffies: list[list[int]], zones: dict[str, int]) -> None:
    (root / "proc").mkdir(parents=True, exist_ok=True)
    lines = ["cpu  " + " ".join(str(sum(c[i] for c in jiffies)) for i in range(len(jiffies[0])))]
    lines += [f"cpu{i} " + " ".join(map(str, c)) for i, c in enumerate(jiffies)]
    (root / "proc" / "stat").write_text("\n".join(lines) + "\nintr 1 2 3\n")
    (root / "proc" / "meminfo").write_text(
        "MemTotal:        8000000 kB\nMemFree:  1000000 kB\nMemAvailable:    6000000 kB\n"
    )
    for i, (kind, milli_c) in enumerate(zones.items()):
        z = root / "sys" / "class" / "thermal" / f"thermal_zone{i}"
        z.mkdir(parents=True, exist_ok=True)
        (z / "type").write_text(kind + "\n")
        (z / "temp").write_text(f"{milli_c}\n")


def test_board_status_from_a_jetson_like_tree(tmp_path):
    # user nice system idle iowait irq softirq
    fake_board(
        tmp_path,
        [[100, 0, 100, 800, 0, 0, 0], [0, 0, 0, 1000, 0, 0, 0]],
        {"CPU-therm": 51500, "GPU-therm": 47000, "Tboard_tegra": 39000},
    )
    (tmp_path / "sys" / "devices" / "gpu.0").mkdir(parents=True)
    (tmp_path / "sys" / "devices" / "gpu.0" / "load").write_text("346\n")
    board = BoardStatus(root=tmp_path, storage_path=tmp_path)
    first = board.sample()
    assert first["cpu_cores"] == [20, 0] + [U8_UNUSED] * 6  # since boot
    fake_board(tmp_path, [[200, 0, 200, 1400, 200, 0, 0], [50, 0, 50, 1900, 0, 0, 0]], {})
    f = board.sample()
    assert f["cpu_cores"][:2] == [20, 10]  # busy share of the jiffies since the last sample (iowait is idle)
    assert f["temperature_core"] == [52] + [I8_UNUSED] * 7 and f["temperature_board"] == 39
    assert f["gpu_cores"][0] == 35 and (f["ram_usage"], f["ram_total"]) == (1953, 7812)
    assert 0 < f["storage_usage"][0] <= f["storage_total"][0]
    assert summary_line(f) == "cpu 15 % (2 cores), 52 C, mem 1.9/7.6 GiB"


def test_board_status_without_thermal_zones_sends_them_as_unused(tmp_path):
    fake_board(tmp_path, [[1, 0, 1, 8, 0, 0, 0]], {})
    f = BoardStatus(root=tmp_path).sample()
    assert f["temperature_board"] == I8_UNUSED and set(f["temperature_core"]) == {I8_UNUSED}
    assert f["gpu_cores"] == [U8_UNUSED] * 4 and f["storage_usage"][0] == 0xFFFFFFFF
    assert summary_line(f) == "cpu 20 % (1 cores), mem 1.9/7.6 GiB"
