"""Kill a mission mid-way (SIGKILL) and resume it: no recorded measurement is lost."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from onboard.runtime.mission import MissionRunner
from onboard.runtime.outputs import mission_summary
from onboard.runtime.recorder import read_checkpoint
from tests.fakes.mission import FakeTTA, make_parts, mission_cfg

TESTS_DIR = Path(__file__).resolve().parent.parent
WORKER = """
import asyncio, sys, pathlib
sys.path.insert(0, {tests!r})
from tests.fakes.mission import FakeTTA, make_parts, mission_cfg
from onboard.runtime.mission import MissionRunner
tmp = pathlib.Path({tmp!r})
cfg = mission_cfg(tmp, budget=60)
asyncio.run(MissionRunner(make_parts(cfg, speedup=150, tta=FakeTTA()), cfg.output_dir).run())
"""


def step_events(out: Path) -> list[dict]:
    rows = []
    for line in (out / "events.jsonl").read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except ValueError:
            continue  # a line torn by the kill
    return [r for r in rows if r["event"] == "step"]


def test_killed_mission_resumes_without_losing_measurements(tmp_path):
    cfg = mission_cfg(tmp_path, budget=60)
    out = cfg.output_dir
    proc = subprocess.Popen(
        [sys.executable, "-c", WORKER.format(tests=str(TESTS_DIR.parent), tmp=str(tmp_path))]
    )
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            ck = read_checkpoint(out) if (out / "checkpoint.json").exists() else None
            if ck is not None and len(ck["counts"]) >= 20:
                break
            assert proc.poll() is None, "worker ended before it could be killed"
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    killed = read_checkpoint(out)
    assert not killed["finished"] and 20 <= len(killed["counts"]) < 61
    killed_steps = step_events(out)

    runner = MissionRunner(make_parts(cfg, speedup=150, tta=FakeTTA()), out, checkpoint=killed)
    summary = mission_summary(asyncio.run(runner.run()))
    assert summary["end_reason"] == "budget_end" and summary["steps"] == 60 and summary["sessions"] == 2
    final = read_checkpoint(out)
    k = len(killed["counts"])
    assert final["counts"][:k] == killed["counts"]
    assert final["trajectory"][:k] == killed["trajectory"]
    assert final["detections"][: len(killed["detections"])] == killed["detections"]
    ids = [d["track_id"] for d in final["detections"]]
    assert len(ids) == len(set(ids))  # a target found before the kill is not counted again
    assert len(final["counts"]) == 61 and final["finished"]
    steps = step_events(out)
    assert steps[: len(killed_steps)] == killed_steps  # the log was appended, not rewritten
    missing = set(range(61)) - {s["step"] for s in steps}
    assert missing <= {k - 1}  # only a kill between checkpoint and log line can drop that one line
    assert summary["tta_submitted"] >= killed["tta"]["tta_submitted"]


def _flat_parts(cfg):
    import numpy as np

    parts = make_parts(cfg)
    parts.initial_map = np.zeros((24, 24))  # no gradient anywhere: IS moves by its seeded RNG alone
    return parts


def test_resumed_mission_makes_the_unkilled_runs_decisions(tmp_path):
    """The planner's state (here IS's RNG, drawn at every move on a flat map) is rebuilt on resume by
    replaying its decisions, so the trajectory equals the run that was never killed."""
    for sub in ("whole", "killed"):
        (tmp_path / sub).mkdir()
    whole_cfg = mission_cfg(tmp_path / "whole", budget=30, tta={"enabled": False})
    whole = MissionRunner(_flat_parts(whole_cfg), whole_cfg.output_dir)
    assert asyncio.run(whole.run()).end_reason == "budget_end"

    cfg = mission_cfg(tmp_path / "killed", budget=30, tta={"enabled": False})
    first = MissionRunner(_flat_parts(cfg), cfg.output_dir)

    async def kill_at_step_12():
        task = asyncio.ensure_future(first.run())
        while len(first.counts) < 13:
            await asyncio.sleep(0)
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)

    asyncio.run(kill_at_step_12())
    ck = read_checkpoint(cfg.output_dir)
    assert not ck["finished"] and len(ck["counts"]) == 13
    resumed = MissionRunner(_flat_parts(cfg), cfg.output_dir, checkpoint=ck)
    assert asyncio.run(resumed.run()).end_reason == "budget_end"
    assert resumed.state.trajectory == whole.state.trajectory
    kinds = [json.loads(line)["event"] for line in (cfg.output_dir / "events.jsonl").read_text().splitlines()]
    assert "resume_replay_diverged" not in kinds and kinds.count("mission_start") == 2
