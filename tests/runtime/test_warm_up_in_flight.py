"""Nothing is imported during a flight: the TTA warm-up paid every one-off cost before take-off.

The first real TTA update imports torch._dynamo and sympy (800+ modules) in the worker thread;
when the warm-up did not step (the onboard mode returned early on its zero-count sample), that
happened mid-flight, holding the GIL, and the objects it left made the worker's full garbage
collections 30-40 ms long: the loop lagged 33-73 ms while TTA ran (the demo mission's
loop_lag_tta_max_ms). Here a real mission runs in a fresh process with an audit hook that
records every import after the pre-flight `gc.freeze()`; none may come before `mission_end`
(the outputs - GIF, tables - import theirs afterwards, off the flight).
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

PROBE = textwrap.dedent(
    """
    import gc, json, sys, threading, time
    seen = []
    def hook(event, args):
        if event == "import" and gc.get_freeze_count() > 0:
            seen.append((time.time(), threading.current_thread().name, args[0]))
    sys.addaudithook(hook)
    from onboard.cli import main
    rc = main(["run", "--mission", sys.argv[1], "--quiet", "--speedup", "50"])
    json.dump({"rc": rc, "imports": seen}, open(sys.argv[2], "w"))
    """
)


def test_no_module_is_imported_between_take_off_and_mission_end(tmp_path):
    mission = tmp_path / "mission.yaml"
    mission.write_text(
        "name: warm\nscenario: {synthavs: {split: out, index: 3}}\nbudget: 40\n"
        f"tta: {{period_steps: 8}}\noutput_dir: {tmp_path / 'out'}\n"
    )
    probe, result = tmp_path / "probe.py", tmp_path / "imports.json"
    probe.write_text(PROBE)
    proc = subprocess.run(
        [sys.executable, str(probe), str(mission), str(result)], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = json.loads(result.read_text())
    assert got["rc"] == 0
    events = [json.loads(line) for line in (tmp_path / "out" / "events.jsonl").read_text().splitlines()]
    end = next(e["wall"] for e in events if e["event"] == "mission_end")
    # the flight ran real updates (a step and its likelihood), not only rejections without detections
    stepped = [e for e in events if e["event"].startswith("tta_") and e.get("gain_nats") is not None]
    assert stepped, [e["event"] for e in events]
    in_flight = [(thread, name) for t, thread, name in got["imports"] if t < end]
    assert in_flight == [], in_flight[:20]
    warm = next(e for e in events if e["event"] == "tta_warmup")
    assert warm["latency_s"] > 0
