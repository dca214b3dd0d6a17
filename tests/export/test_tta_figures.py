"""export/tta_figures.py: the before/after picture flies the bench's own episode."""

from __future__ import annotations

import cv2
import numpy as np

from export import tta_figures
from onboard.bench.suites import BenchOptions
from onboard.bench.synth_suite import SynthJob, fly_synth_episode


def test_the_figure_flies_what_the_bench_flies_and_is_written(tmp_path):
    # `searchtta bench --suite synth --split out --planner is --budget 40 --seed 4000 --tta`: onboard, mlp
    opts = BenchOptions(
        "synth", "out", "is", 40, seed=4000, tta=True, tta_scope="mlp", extra={"tta_mode": "onboard"}
    )
    bench = fly_synth_episode(SynthJob(2, "out2", "out"), opts)
    first, last, trajectory, found = tta_figures.fly("out", 2, 4000, 40, "onboard", "mlp")
    assert trajectory == list(bench.state.trajectory)
    np.testing.assert_array_equal(first, bench.maps[0])
    np.testing.assert_array_equal(last, bench.maps[-1])
    assert len(found) == sum(1 for n in bench.state.new_per_step if n > 0)
    assert (
        tta_figures.main(["--out", str(tmp_path), "--seed", "4000", "--episodes", "out:2", "--budget", "40"])
        == 0
    )
    img = cv2.imread(str(tmp_path / "tta_before_after.png"))
    assert img is not None and img.shape[1] == 4 * tta_figures.PANEL and img.shape[0] > tta_figures.PANEL
