"""The runtime-path probe measures its own memory: a fresh process must not report its parent's peak."""

import subprocess
import sys

import numpy as np

from onboard.vision.profiling import peak_rss_mb

CHILD = "from onboard.vision.profiling import peak_rss_mb; print(peak_rss_mb())"


def test_a_fresh_process_does_not_inherit_the_parents_peak_rss():
    ballast = np.ones(40_000_000)  # 305 MiB, every page written
    parent = peak_rss_mb()
    child = float(
        subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, check=True).stdout
    )
    assert ballast[-1] == 1.0 and parent > 305 and child < parent - 200  # ru_maxrss would say child >= parent
