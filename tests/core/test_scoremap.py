"""Score-map maths against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.core.scoremap import (
    LOGIT_SCALE,
    ScoreMap,
    blur,
    map_is_valid,
    map_problem,
    min_max_normalise,
    patch_scores,
    planner_map,
    to_grid,
)

K = np.array([1, 4, 6, 4, 1]) / 16


def test_logit_scale_is_reference_temperature():
    assert abs(LOGIT_SCALE - 14.2857) < 1e-4


def test_patch_scores_hand_values():
    query = np.array([1.0, 0.0])
    patches = np.array([[1.0, 0.0], [0.0, 3.0], [-2.0, 0.0], [1.0, 1.0]])  # unnormalised on purpose
    got = patch_scores(patches, query)
    sig = lambda z: 1 / (1 + math.exp(-z))  # noqa: E731
    want = [sig(LOGIT_SCALE), 0.5, sig(-LOGIT_SCALE), sig(LOGIT_SCALE / math.sqrt(2))]
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_patch_scores_rejects_bad_shapes_and_zero_vectors():
    with pytest.raises(ValueError, match="do not match"):
        patch_scores(np.ones((4, 3)), np.ones(2))
    with pytest.raises(ValueError, match="zero-length"):
        patch_scores(np.ones((4, 2)), np.zeros(2))


def test_to_grid_is_row_major():
    grid = to_grid(np.arange(576.0))
    assert grid[0, 1] == 1 and grid[1, 0] == 24 and grid[23, 23] == 575
    with pytest.raises(ValueError):
        to_grid(np.arange(575.0))


def test_blur_impulse_in_interior_is_outer_product_kernel():
    x = np.zeros((24, 24))
    x[10, 12] = 1.0
    y = blur(x)
    np.testing.assert_allclose(y[8:13, 10:15], np.outer(K, K), atol=1e-12)
    assert y.sum() == pytest.approx(1.0)


def test_blur_border_is_reflect_101():
    # Reflect-101 mirrors about the edge pixel (x[-1] = x[1]): an impulse ON the edge is not
    # duplicated (weights 6, 4, 1 survive) while one next to the edge is counted twice at the edge.
    x = np.zeros((24, 24))
    x[0, 0] = 1.0
    y = blur(x)
    np.testing.assert_allclose(y[:3, :3], np.outer(K[2:], K[2:]), atol=1e-12)
    x = np.zeros((24, 24))
    x[1, 12] = 1.0
    y = blur(x)
    assert y[0, 12] == pytest.approx((4 + 4) / 16 * 6 / 16)
    assert y[1, 12] == pytest.approx((6 + 1) / 16 * 6 / 16)  # row 1 sees rows -1..3; row -1 mirrors row 1


def test_min_max_and_constant_map():
    np.testing.assert_allclose(min_max_normalise(np.array([[2.0, 4.0], [3.0, 6.0]])), [[0, 0.5], [0.25, 1]])
    np.testing.assert_array_equal(min_max_normalise(np.full((3, 3), 0.7)), np.zeros((3, 3)))
    np.testing.assert_array_equal(min_max_normalise(np.array([[np.nan, 1.0]])), np.zeros((1, 2)))


def test_planner_map_impulse_hand_values():
    x = np.full((24, 24), 0.5)
    x[10, 12] = 0.5 + 0.256  # blurred bump peak = 0.256 * 36/256 = 0.036 above the 0.5 floor
    m = planner_map(x)
    assert m.min() == 0.0 and m[10, 12] == pytest.approx(1.0)
    assert m[10, 13] == pytest.approx(24 / 36) and m[8, 10] == pytest.approx(1 / 36)
    assert m[0, 0] == 0.0


def test_map_validity_guard():
    good = np.random.default_rng(0).random((24, 24))
    assert map_is_valid(good) and map_problem(good) is None
    bad = good.copy()
    bad[3, 4] = np.nan
    assert "NaN" in map_problem(bad)
    bad[3, 4] = np.inf
    assert not map_is_valid(bad)
    assert "collapsed" in map_problem(np.full((24, 24), 0.3) + 1e-9 * good)
    assert map_is_valid(np.full((24, 24), 0.3) + 1e-9 * good, min_range=1e-10)
    assert "2-D" in map_problem(np.zeros(576))


def test_score_map_from_embeddings():
    rng = np.random.default_rng(1)
    patches = rng.normal(size=(576, 8))
    query = rng.normal(size=8)
    sm = ScoreMap.from_embeddings(patches, query)
    cos = patches @ query / np.linalg.norm(patches, axis=1) / np.linalg.norm(query)
    np.testing.assert_allclose(sm.probabilities.reshape(-1), 1 / (1 + np.exp(-cos / 0.07)))
    np.testing.assert_allclose(sm.planner, planner_map(sm.probabilities))
    assert sm.problem() is None and sm.planner.shape == (24, 24)
