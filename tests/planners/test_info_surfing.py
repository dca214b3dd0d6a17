import numpy as np

from onboard.core.episode import EpisodeState
from onboard.planners.info_surfing import (
    VISIT_DECAY,
    InformationSurfingPlanner,
    local_window,
    surf_gradient,
    surf_maps,
)


def _planner(score_map, start=(12, 12), seed=0):
    st = EpisodeState(targets=[], start=start, budget=50)
    p = InformationSurfingPlanner()
    p.reset(st, score_map, seed=seed)
    return p, st


def test_climbs_towards_a_peak():
    m = np.zeros((24, 24))
    m[12, 16] = 1.0  # peak 4 cells to the right
    p, st = _planner(m)
    assert p.next_cell(st) == (12, 13)


def test_window_zero_outside_and_thresholded():
    m = np.full((24, 24), 1e-4)
    m[0, 0] = 0.5
    w = local_window(m, (0, 0))
    assert w.shape == (11, 11) and w[:5].sum() == 0 and w[5, 5] == 0.5 and w[6, 6] == 0.0


def test_surf_maps_components_by_hand():
    w = np.zeros((11, 11))
    w[0, 0] = 1.0  # only the 5x5 stride-3 pool (rows/cols 0..4) and nothing else sees this corner
    m = surf_maps(w)
    expected = np.zeros((3, 3))
    expected[0, 0] = 0.25
    assert np.allclose(m, expected)
    w = np.zeros((11, 11))
    w[5, 7] = 1.0  # right of centre by 2
    m = surf_maps(w)
    assert m[1, 2] > m[1, 0] and np.allclose(surf_gradient(np.pad(w, 7)[2:26, 2:26], (10, 10)), [0, 1])


def test_reverse_is_invalid_then_forced_at_dead_end():
    m = np.zeros((24, 24))
    m[12, 8] = 1.0  # peak to the left
    p, st = _planner(m)
    p.last_move = (0, 1)  # we just moved right: going back left is a reversal
    nxt = p.next_cell(st)
    assert nxt != (12, 11)
    # corner, previous move up-into-corner: only valid non-reverse is right
    p, st = _planner(np.zeros((24, 24)), start=(0, 0))
    p.last_move = (-1, 0)
    assert p.next_cell(st) == (0, 1)


def test_zero_gradient_move_is_seeded():
    flat = np.zeros((24, 24))
    runs = []
    for _ in range(2):
        p, st = _planner(flat, seed=7)
        path = []
        for _ in range(10):
            c = p.next_cell(st)
            st.step(c)
            path.append(c)
        runs.append(path)
    assert runs[0] == runs[1]


def test_visit_decay_and_map_replacement():
    m = np.ones((24, 24)) * 0.5
    m[12, 13] = 1.0
    p, st = _planner(m)
    c = p.next_cell(st)
    st.step(c)
    assert c == (12, 13) and p.info[c] == VISIT_DECAY
    new = np.ones((24, 24))
    p.update_map(new, st)
    assert p.info[c] == VISIT_DECAY and p.info[12, 12] == 1.0  # start is not a move destination
