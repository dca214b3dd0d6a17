"""planner: rl - the ONNX attention policy in the planner: registry, never off the grid, greedy on
the masked log-probabilities, the reference quirks only behind the switch."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from export.policy_onnx import export_policy
from onboard.core.episode import MOVES_8, EpisodeState
from onboard.planners import PLANNERS, make_planner
from onboard.planners.attention_policy import PolicyNet
from onboard.planners.rl import RLPlanner, observation


@pytest.fixture(scope="module")
def tiny_policy(tmp_path_factory):
    torch.manual_seed(3)
    net = PolicyNet(encoder_layers=1)
    return export_policy(net, tmp_path_factory.mktemp("policy") / "policy.onnx")


def _fly(planner, score_map, start, budget):
    st = EpisodeState(targets=[], start=start, budget=budget, connectivity=planner.connectivity)
    planner.reset(st, score_map)
    while not st.done:
        st.step(planner.next_cell(st))  # raises on an off-grid or non-adjacent cell
    return st


def test_registered_and_8_connected():
    assert "rl" in PLANNERS
    p = make_planner("rl")
    assert isinstance(p, RLPlanner) and p.connectivity == 8 and not p.reference_quirks


def test_missing_policy_fails_at_reset(tmp_path):
    p = RLPlanner(policy=tmp_path / "none.onnx")
    st = EpisodeState(targets=[], start=(3, 3), budget=5, connectivity=8)
    with pytest.raises(FileNotFoundError, match="none.onnx"):
        p.reset(st, np.zeros((24, 24)))


def test_another_grid_size_fails_at_reset_in_plain_words():
    st = EpisodeState(targets=[], start=(1, 1), budget=5, n=4, connectivity=8)
    with pytest.raises(ValueError, match=r"is for a 24x24 grid \(576 nodes\), this map is 4x4"):
        make_planner("rl").reset(st, np.zeros((4, 4)))


@pytest.mark.parametrize("quirks", [False, True])
def test_never_leaves_the_grid_from_corners_and_edges(tiny_policy, quirks):
    rng = np.random.default_rng(0)
    for start in ((0, 0), (0, 23), (23, 0), (23, 23), (0, 12), (12, 23)):
        st = _fly(RLPlanner(policy=tiny_policy, reference_quirks=quirks), rng.random((24, 24)), start, 25)
        assert len(st.trajectory) == 26
        if quirks:
            assert (0, 0) not in st.trajectory[1:]  # the reference never enters node 0


def test_takes_the_best_allowed_slot(tiny_policy):
    p = RLPlanner(policy=tiny_policy)
    m = np.random.default_rng(1).random((24, 24))
    st = EpisodeState(targets=[], start=(0, 5), budget=10, connectivity=8)
    p.reset(st, m)
    obs = observation(m, st.visit_counts() > 0, st.position)
    logp = p.session.run(["logp"], obs)[0][0]
    logp[~obs["slot_mask"][0]] = -np.inf  # top edge: UL, U, UR are off the grid
    assert obs["slot_mask"][0].tolist() == [False, False, False, True, True, True, True, True]
    dr, dc = MOVES_8[int(np.argmax(logp))]
    assert p.next_cell(st) == (0 + dr, 5 + dc)


def test_quirk_first_map_and_late_updates(tiny_policy):
    m = np.random.default_rng(2).random((24, 24))
    clean, quirky = RLPlanner(policy=tiny_policy), RLPlanner(policy=tiny_policy, reference_quirks=True)
    st = EpisodeState(targets=[], start=(10, 10), budget=10, connectivity=8)
    clean.reset(st, m)
    quirky.reset(st, m)
    zeros_obs = observation(np.zeros((24, 24)), st.visit_counts() > 0, st.position, reference_quirks=True)
    first = quirky.log_probs(st)[0]
    np.testing.assert_allclose(first, quirky.session.run(["logp"], zeros_obs)[0][0], atol=1e-6)
    assert not np.allclose(clean.log_probs(st)[0][1:], first[1:], atol=1e-4)
    quirky.next_cell(st)  # after the first decision the real map is in use
    np.testing.assert_allclose(quirky._map, m)
    new = np.flipud(m)
    clean.update_map(new, st)
    quirky.update_map(new, st)
    np.testing.assert_allclose(clean._map, new)
    np.testing.assert_allclose(quirky._map, m)  # one decision late
    quirky.next_cell(st)
    np.testing.assert_allclose(quirky._map, new)


def test_shipped_policy_flies():
    from onboard.planners.rl import default_policy_path

    path = default_policy_path()
    assert path.is_file() and path.stat().st_size < 10_000_000  # the embedded default: a few MB
    m = np.zeros((24, 24))
    m[20:, 20:] = 1.0  # all the value in the far corner
    st = _fly(make_planner("rl"), m, (0, 0), 12)
    assert len(set(st.trajectory)) == 13  # no revisits on the way
    assert st.trajectory[-1][0] + st.trajectory[-1][1] >= 12  # heads towards the value
