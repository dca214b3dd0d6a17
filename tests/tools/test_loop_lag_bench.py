"""The loop-lag benchmark's pieces that run without a ViT-L bundle: the bare probe and its CLI."""

from __future__ import annotations

import pytest

from onboard.tools.loop_lag_bench import bare, main


def test_bare_probe_runs_in_a_fresh_process_and_reports_the_monitor_figures():
    row = bare(0.3)
    assert row["loop_lag_samples"] > 10  # 5 ms sleeps for 0.3 s
    assert row["loop_lag_max_ms"] >= 0.0 and row["loop_lag_off_cpu_stalls"] >= 0


def test_unknown_arm_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--arms", "tta,warp"])
    assert exc.value.code == 2
    assert "--arms takes tta, no-tta and bare" in capsys.readouterr().err
