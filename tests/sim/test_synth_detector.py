"""The SynthAVS detector model: perfect by default, recall < 1, false positives, confidences,
common random numbers across arms."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.core.episode import EpisodeState
from onboard.core.grid import CELL_CENTRES
from onboard.sim.synthavs.detector import DetectorModel, EpisodeDetector

Y, X = int(CELL_CENTRES[5]), int(CELL_CENTRES[5])
TARGETS = np.array([[Y, X], [Y + 3, X - 4], [int(CELL_CENTRES[9]), int(CELL_CENTRES[9])]])
PATH = [(5, 5), (5, 6), (5, 5), (6, 5), (5, 5), (5, 6)]


def test_perfect_detector_is_the_reference_sensor():
    det = EpisodeDetector(DetectorModel(), TARGETS)
    state = EpisodeState(targets=TARGETS, start=PATH[0], budget=10)
    for cell in PATH[1:]:
        state.step(cell)
    for cell in PATH:
        det.observe(cell)
    assert det.true_per_step == state.new_per_step and det.weight_per_step == [2.0, 0, 0, 0, 0, 0]
    assert det.reported == state.found and det.false_positives == 0


def test_recall_false_positives_and_confidences():
    model = DetectorModel(recall=0.5, fp_per_step=0.5)
    seen, fps, tp_conf, fp_conf = 0, 0, [], []
    for key in range(400):
        det = EpisodeDetector(model, TARGETS[:1], seed=(key,))
        r = det.observe((5, 5))
        seen += r.new_true
        fps += r.false_positives
        tp_conf += list(r.confidences[: r.new_true])
        fp_conf += list(r.confidences[r.new_true :])
        assert r.weight == pytest.approx(sum(r.confidences))
    assert 0.42 < seen / 400 < 0.58 and 0.4 < fps / 400 < 0.6
    assert 0.7 < np.mean(tp_conf) < 0.8 and 0.33 < np.mean(fp_conf) < 0.47  # Beta(6,2), Beta(2,3)


def test_a_reported_target_is_not_reported_again_and_a_missed_one_can_be_later():
    late = 0
    for key in range(20):
        det = EpisodeDetector(DetectorModel(recall=0.3), TARGETS[:1], seed=(key,))
        hits = [det.observe((5, 5)).new_true for _ in range(40)]
        assert sum(hits) == 1  # reported once; later sightings are duplicates
        late += hits[0] == 0  # missed on the first pass, reported on a revisit
    assert late > 5


def test_draws_are_common_random_numbers_per_cell_and_visit():
    model = DetectorModel(recall=0.6, fp_per_step=0.3)
    a = EpisodeDetector(model, TARGETS, seed=(1, 2, 3))
    b = EpisodeDetector(model, TARGETS, seed=(1, 2, 3))
    ra = [a.observe(c) for c in PATH]
    # arm b flies elsewhere first; its first visit of (5, 5) still meets the same detector
    b.observe((9, 9))
    rb = b.observe((5, 5))
    assert rb.confidences[: rb.new_true] == ra[0].confidences[: ra[0].new_true]
    assert rb.false_positives == ra[0].false_positives
    c = EpisodeDetector(model, TARGETS, seed=(1, 2, 4))
    assert [c.observe(x) for x in PATH] != ra


def test_bad_models_are_refused():
    for kw in ({"recall": 0.0}, {"recall": 1.2}, {"fp_per_step": -0.1}, {"fp_per_step": 9.0}):
        with pytest.raises(ValueError):
            DetectorModel(**kw)
