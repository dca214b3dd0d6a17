"""The device profile's `threads` reaches the rl planner's onnxruntime session: through
make_planner, through the mission assembly (build_parts) and through `searchtta profile`'s
planner latencies."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from onboard.device_profile import PROFILES_DIR, load_profile
from onboard.planners import make_planner
from onboard.planners.rl import RLPlanner, default_policy_path

pytestmark = pytest.mark.skipif(not default_policy_path().is_file(), reason="no shipped policy.onnx")


def _session_threads(planner: RLPlanner) -> int:
    return int(planner.session.get_session_options().intra_op_num_threads)


def test_make_planner_passes_threads_to_rl_only():
    rl = make_planner("rl", threads=3)
    assert isinstance(rl, RLPlanner) and rl.threads == 3 and _session_threads(rl) == 3
    assert _session_threads(make_planner("rl")) == 1  # the default
    assert make_planner("is", threads=3).name == "is"  # numpy planners ignore it
    with pytest.raises(ValueError, match="unknown planner"):
        make_planner("nope", threads=2)


def test_mission_planner_uses_the_profile_threads(tmp_path):
    from onboard.config import load_mission
    from onboard.runtime.assemble import build_parts
    from onboard.runtime.cli import DEMO_MISSION_FILE

    cfg = dataclasses.replace(load_mission(DEMO_MISSION_FILE), planner="rl", output_dir=tmp_path / "out")
    yaml = (PROFILES_DIR / "x86-cpu-2.yaml").read_text()
    assert "\nthreads: 1\n" in yaml
    three = tmp_path / "x86-cpu-2-three.yaml"
    three.write_text(yaml.replace("\nthreads: 1\n", "\nthreads: 3\n"))
    for profile, want in ((load_profile("x86-cpu-2"), 1), (load_profile(three), 3)):
        assert profile.threads == want
        parts = build_parts(cfg, profile)
        assert isinstance(parts.planner, RLPlanner)
        assert parts.planner.threads == want and _session_threads(parts.planner) == want


def test_profile_latencies_use_the_thread_count():
    from onboard.tools.profile_cli import planner_latencies

    score = np.random.default_rng(0).random((24, 24))
    out = planner_latencies(score, 24, steps=3, threads=2)
    assert out["rl"]["threads"] == 2 and out["rl"]["decisions"] == 3
    assert "threads" not in out["is"]
    assert _session_threads(make_planner("rl", threads=2)) == 2  # the session it timed (shared per process)
