"""The episode runner: a map pair's `flown` reaches the planner, its `estimate` the RMSE."""

import numpy as np

from onboard.bench.episode_runner import run_episode
from onboard.core.metrics import rmse
from onboard.core.scoremap import NewMap
from onboard.planners import make_planner

PRIOR = np.linspace(0.0, 1.0, 576).reshape(24, 24)
FLOWN = PRIOR[::-1].copy()
ESTIMATE = PRIOR.T.copy()
GT = np.random.default_rng(0).uniform(size=(24, 24))


class _Recording:
    """The lawnmower, recording every map it is handed."""

    def __init__(self) -> None:
        self.inner = make_planner("lawnmower")
        self.connectivity = self.inner.connectivity
        self.maps: list[np.ndarray] = []

    def start_cell(self, default, n):
        return self.inner.start_cell(default, n)

    def reset(self, state, score_map, seed=0):
        self.inner.reset(state, score_map, seed=seed)

    def next_cell(self, state):
        return self.inner.next_cell(state)

    def update_map(self, score_map, state):
        self.maps.append(score_map)
        self.inner.update_map(score_map, state)


def _fly(new):
    planner = _Recording()
    calls = []

    def adapter(state):
        calls.append(state.steps_taken)
        return new if state.steps_taken == 3 else None

    metrics, _ = run_episode(np.zeros((0, 2)), (0, 0), 8, planner, PRIOR, adapter=adapter, gt_map=GT)
    return metrics, planner.maps


def test_a_map_pair_flies_flown_and_scores_the_estimate():
    metrics, maps = _fly(NewMap(FLOWN, ESTIMATE))
    assert len(maps) == 1 and maps[0] is FLOWN
    assert metrics.rmse_first == rmse(PRIOR, GT)
    assert metrics.rmse_mid == metrics.rmse_last == rmse(ESTIMATE, GT) != rmse(FLOWN, GT)
    assert metrics.rmse_flown_last == rmse(FLOWN, GT)


def test_a_plain_map_is_flown_and_scored():
    metrics, maps = _fly(FLOWN)
    assert len(maps) == 1 and maps[0] is FLOWN
    assert metrics.rmse_last == metrics.rmse_flown_last == rmse(FLOWN, GT)
