"""EventLog: records go to the file first, then to each sink; a failing sink is dropped, nothing lost;
a line torn by a kill is closed on the next session and skipped on reading."""

from __future__ import annotations

import json

import numpy as np

from onboard.clock import SimClock
from onboard.runtime.recorder import EventLog, read_events
from onboard.runtime.safety import Reason


def test_sinks_get_every_record_and_a_failing_sink_is_dropped(tmp_path):
    log = EventLog(tmp_path / "events.jsonl", SimClock(speedup=float("inf")))
    got: list[str] = []

    def broken(rec):
        raise RuntimeError("display gone")

    log.subscribe(lambda rec: got.append(rec["event"]))
    log.subscribe(broken)
    log("step", step=1)
    log("detection", step=1)
    log.close()
    lines = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert [r["event"] for r in lines] == ["step", "sink_failed", "detection"]
    assert "display gone" in lines[1]["error"]
    assert got == ["step", "sink_failed", "detection"]  # the good sink saw everything, incl. the failure


def test_a_torn_last_line_is_closed_before_appending(tmp_path):
    path = tmp_path / "events.jsonl"
    path.write_text('{"event": "step"}\n{"event": "ste')  # killed mid-write
    log = EventLog(path, SimClock(speedup=float("inf")))
    log("mission_start")
    log.close()
    lines = path.read_text().splitlines()
    assert lines[1] == '{"event": "ste' and json.loads(lines[2])["event"] == "mission_start"


def test_torn_lines_are_skipped_on_reading_and_the_log_goes_on_after_them(tmp_path):
    path = tmp_path / "events.jsonl"
    clock = SimClock(speedup=float("inf"))
    first = EventLog(path, clock)
    first("step", step=0)
    first.close()
    with path.open("a") as fh:
        fh.write('{"event": "step", "st')  # killed mid-line
    second = EventLog(path, clock)  # the resumed session
    second("mission_start", session=2)
    second("safety_reaction", reason=Reason.LINK_LOST)  # enums are written as their names
    second.close()
    with path.open("a") as fh:
        fh.write('{"event": "mission_e')  # killed again, at the very end
    recs = read_events(path)
    assert [r["event"] for r in recs] == ["step", "mission_start", "safety_reaction"]
    assert recs[1]["session"] == 2 and recs[2]["reason"] == "link_lost"
    assert path.read_text().count("\n") == 4  # the torn line kept on its own line, not glued to the next
    assert read_events(tmp_path / "missing.jsonl") == []


def test_records_handed_to_sinks_carry_plain_values(tmp_path):
    log = EventLog(tmp_path / "events.jsonl", SimClock(speedup=float("inf")))
    got: list[dict] = []
    log.subscribe(got.append)
    log("step", cell=(3, 4), reason=Reason.WATCHDOG, value=np.float32(0.5), arr=np.arange(2))
    log.close()
    rec = got[0]
    assert rec["cell"] == [3, 4] and rec["value"] == 0.5 and rec["arr"] == [0, 1]
    assert rec["reason"] == "watchdog" and type(rec["reason"]) is str
    assert json.loads((tmp_path / "events.jsonl").read_text()) == rec
