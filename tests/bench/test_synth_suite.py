import numpy as np

from onboard.bench.synth_suite import _adapter, detector_model
from onboard.core.episode import EpisodeState
from onboard.core.grid import CELL_CENTRES
from onboard.sim.synthavs.detector import DetectorModel, EpisodeDetector


class _FakeEngine:
    """Stands in for a TTA engine: records the samples of every update."""

    def __init__(self, result="map") -> None:
        self.calls: list = []
        self.result = result

    def update(self, samples, step):
        self.calls.append((list(samples), step))
        return None if self.result is None else np.linspace(0.0, 1.0, 576).reshape(24, 24)


def _two_targets():
    y0, x0, x1 = int(CELL_CENTRES[5]), int(CELL_CENTRES[5]), int(CELL_CENTRES[6])
    # one target seen from the start cell (5, 5) only, one seen from (5, 6)'s far side only
    return np.array([[y0, x0 - 5], [y0, x1 + 5]])


def test_start_sample_enters_tta_with_count_zero():
    targets = _two_targets()
    st = EpisodeState(targets=targets, start=(5, 5), budget=5)
    assert st.new_per_step == [1]
    engine = _FakeEngine()
    adapt = _adapter(engine, EpisodeDetector(DetectorModel(), targets))
    st.step((5, 6))
    assert st.new_per_step == [1, 1]
    assert adapt(st) is not None  # a new target: the update runs
    samples, step = engine.calls[-1]
    assert step == 1 and samples == [((5, 5), 0), ((5, 6), 1)]


def test_a_rejected_update_keeps_the_map_and_the_detector_sets_the_counts():
    targets = _two_targets()
    st = EpisodeState(targets=targets, start=(5, 5), budget=5)
    engine = _FakeEngine(result=None)
    det = EpisodeDetector(DetectorModel(recall=0.99, fp_per_step=0.0), targets, seed=(0,))
    adapt = _adapter(engine, det)
    st.step((5, 6))
    assert adapt(st) is None  # the engine rejected its update: keep the current map
    assert len(det.true_per_step) == 2  # the start cell and (5, 6) were observed
    samples, _ = engine.calls[-1]
    assert samples[0] == ((5, 5), 0) and samples[1][1] == det.weight_per_step[1]
    assert 0 < det.weight_per_step[1] < 1  # confidence-weighted, not a count of 1


def test_tta_samples_keep_revisits():
    from onboard.bench.synth_suite import tta_samples

    assert tta_samples([(0, 0), (0, 1), (0, 0)], [2, 1, 0]) == [((0, 0), 0), ((0, 1), 1), ((0, 0), 0)]


def test_detector_options():
    from types import SimpleNamespace

    import pytest

    from onboard.errors import UserError

    assert detector_model(SimpleNamespace(extra={})).perfect
    m = detector_model(SimpleNamespace(extra={"detector_recall": 0.8, "detector_fp_rate": 0.02}))
    assert (m.recall, m.fp_per_step) == (0.8, 0.02)
    with pytest.raises(UserError, match="recall"):
        detector_model(SimpleNamespace(extra={"detector_recall": 0.0}))


def test_the_adapter_hands_the_planner_the_engines_map_and_its_estimate_beside_it():
    """A plain engine's map is flown and scored alike (NewMap of one map); a union engine's
    estimate comes beside it (onboard/vision/tta_onboard.new_map_of)."""
    targets = _two_targets()
    st = EpisodeState(targets=targets, start=(5, 5), budget=5)
    st.step((5, 6))
    new = _adapter(_FakeEngine(), EpisodeDetector(DetectorModel(), targets))(st)
    assert new is not None and new.estimate is new.flown


def test_a_map_that_fails_the_guard_is_not_applied():
    class _Bad(_FakeEngine):
        def update(self, samples, step):
            super().update(samples, step)
            return np.full((24, 24), np.nan)

    targets = _two_targets()
    st = EpisodeState(targets=targets, start=(5, 5), budget=5)
    st.step((5, 6))
    assert _adapter(_Bad(), EpisodeDetector(DetectorModel(), targets))(st) is None
