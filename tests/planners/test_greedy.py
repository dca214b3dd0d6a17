import numpy as np

from onboard.core.episode import EpisodeState
from onboard.planners import make_planner


def test_greedy_goes_to_nearest_high_cell_and_never_stalls():
    m = np.zeros((24, 24))
    m[2, 20] = 1.0
    m[20, 2] = 0.95  # almost as good and nearer to the start
    st = EpisodeState(targets=[], start=(18, 4), budget=40)
    p = make_planner("greedy")
    p.reset(st, m)
    while not st.done:
        st.step(p.next_cell(st))
    assert (20, 2) in st.trajectory[:6]
    assert (2, 20) in st.trajectory
