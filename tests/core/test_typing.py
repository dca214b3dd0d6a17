"""Strict mypy (pyproject.toml [tool.mypy]) reports nothing in the modules typed so far.

The list grows as packages are finished (issue 14 item 7) until a bare `mypy` is clean and CI runs
it; meanwhile this keeps the finished ones from regressing. Errors mypy finds in other modules
while following imports are not this test's business.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TYPED = (
    "onboard/bench",
    "onboard/config.py",
    "onboard/config_yaml.py",
    "onboard/errors.py",
    "onboard/core",
    "onboard/perception",
    "onboard/planners/base.py",
    "onboard/planners/greedy.py",
    "onboard/planners/info_surfing.py",
    "onboard/planners/lawnmower.py",
    "onboard/planners/lookahead.py",
    "onboard/runtime",
    "onboard/sim",
    "onboard/tools",
    "onboard/vehicle/base.py",
    "onboard/vehicle/sitl_lite",
    "onboard/vision/bundle.py",
    "onboard/vision/checkpoint.py",
    "onboard/vision/encoder.py",
    "onboard/vision/encoder_protocol.py",
    "onboard/vision/preprocess.py",
    "onboard/vision/profiling.py",
    "onboard/vision/query_audio.py",
    "onboard/vision/query_bundle.py",
    "onboard/vision/query_clip.py",
    "onboard/vision/query_embed.py",
    "onboard/vision/query_tokenizer.py",
    "onboard/vision/tta.py",
    "onboard/vision/tta_onboard.py",
    "onboard/vision/vit.py",
)


@pytest.mark.timeout(300)
def test_strict_mypy_is_clean_on_the_typed_modules():
    pytest.importorskip("mypy", reason="mypy is in the dev extra")
    run = subprocess.run(
        [sys.executable, "-m", "mypy", "--no-error-summary", "--no-pretty", *TYPED],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=280,
    )
    assert run.returncode in (0, 1), run.stderr  # 2: mypy itself failed (bad config, crash)
    ours = [line for line in run.stdout.splitlines() if line.startswith(TYPED) and ": error:" in line]
    assert ours == [], "\n".join(ours)
