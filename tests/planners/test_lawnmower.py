from onboard.core.episode import EpisodeState
from onboard.planners.lawnmower import LawnmowerPlanner, boustrophedon


def test_boustrophedon_rows():
    p = boustrophedon(24)
    assert p[:3] == [(0, 0), (0, 1), (0, 2)] and p[23] == (0, 23) and p[24] == (1, 23) and p[47] == (1, 0)


def test_lawnmower_starts_top_left_and_covers_then_returns():
    planner = LawnmowerPlanner()
    start = planner.start_cell((12, 12), 24)
    assert start == (0, 0)
    st = EpisodeState(targets=[], start=start, budget=1200)
    planner.reset(st, None)
    while not st.done:
        st.step(planner.next_cell(st))
    assert (st.visit_counts() > 0).all()
    assert st.trajectory[575] == (23, 0) and st.trajectory[1150] == (0, 0) and st.trajectory[1151] == (0, 1)
