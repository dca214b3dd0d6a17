import pytest

from onboard.core.episode import EpisodeState


def test_start_window_counts_and_duplicates():
    # two targets on one pixel inside the start window, one on the border, one far away
    st = EpisodeState(targets=[[10, 10], [10, 10], [0, 5], [300, 300]], start=(0, 0), budget=5)
    assert st.new_per_step == [2] and st.found == {0, 1}


def test_two_targets_on_one_step_and_revisits():
    st = EpisodeState(targets=[[11, 32], [15, 40]], start=(0, 0), budget=3)
    assert st.step((0, 1)) == 2
    assert st.step((0, 0)) == 0
    assert st.step((0, 1)) == 0  # revisit finds nothing new
    assert st.done and st.visit_counts()[0, 1] == 2
    with pytest.raises(RuntimeError):
        st.step((0, 2))


def test_illegal_moves():
    st = EpisodeState(targets=[], start=(0, 0), budget=3)
    with pytest.raises(ValueError):
        st.step((1, 1))  # diagonal with 4-connectivity
    with pytest.raises(ValueError):
        st.step((-1, 0))  # off the grid
    st8 = EpisodeState(targets=[], start=(0, 0), budget=3, connectivity=8)
    st8.step((1, 1))


@pytest.mark.parametrize("kw", [{"budget": 0}, {"start": (24, 0)}, {"targets": [[float("nan"), 1]]}])
def test_bad_episode_inputs(kw):
    args = {"targets": [], "start": (0, 0), "budget": 3, **kw}
    with pytest.raises(ValueError):
        EpisodeState(**args)
