import math

import numpy as np
import pytest
import torch

from onboard.core.sppp import learning_rate, negative_weights, sample_indices, should_trigger, sppp_loss


def test_negative_weights_by_hand():
    labels = np.array([0, 0, 0, 1, 1, 1, 1, 1, 1])  # L_0 = 3, L_1 = 6
    samples = np.array([0, 0, 1, 3])  # revisit of 0: O_0 = 2 distinct, O_1 = 1
    w = negative_weights(samples, labels)
    w0 = min(1, (1 / 9) * (2 / 3) ** 2)
    w1 = min(1, (1 / 9) * (1 / 6) ** 2)
    assert np.allclose(w, [w0, w0, w0, w1])
    assert negative_weights(np.arange(9), np.zeros(9, int)).tolist() == [1 / 9] * 9  # O/L = 1 -> beta


def test_loss_by_hand_numpy_and_torch():
    p = np.array([0.2, 0.9, 0.5])
    c = np.array([0.0, 2.0, 0.0])
    a = np.array([0.1, 0.5, 1.0])
    expected = (0.1 * 0.2) + (0.5 * 0.9 - 4 * 2 * math.log(0.9 + 1e-6)) + (1.0 * 0.5)
    assert sppp_loss(p, c, a) == pytest.approx(expected)
    t = sppp_loss(torch.tensor(p), torch.tensor(c), torch.tensor(a), xp=torch)
    assert float(t) == pytest.approx(expected)


def test_lr_schedule_and_trigger():
    assert learning_rate(0) == 1e-6 and learning_rate(576) == pytest.approx(1e-5)
    assert learning_rate(288) == pytest.approx(5.5e-6) and learning_rate(1000) == pytest.approx(1e-5)
    assert learning_rate(288, scale=10) == pytest.approx(5.5e-5)
    assert should_trigger(5, 1, 4) and should_trigger(40, 0, 20) and not should_trigger(39, 0, 20)


def test_sample_indices_validation():
    idx, counts = sample_indices([((0, 1), 0), ((2, 3), 2)], 24)
    assert idx.tolist() == [1, 51] and counts.tolist() == [0, 2]
    with pytest.raises(ValueError):
        sample_indices([((24, 0), 0)], 24)
    with pytest.raises(ValueError):
        sample_indices([((0, 0), float("nan"))], 24)


# -- onboard mode maths -----------------------------------------------------------------------------
from onboard.core.sppp import (  # noqa: E402
    fit_readout,
    profile_log_likelihood,
    readout_objective,
    tta_samples,
    visit_table,
)


def test_tta_samples_start_counts_zero_and_keep_weights():
    assert tta_samples([(0, 0), (0, 1), (0, 0)], [2, 1, 0]) == [((0, 0), 0), ((0, 1), 1), ((0, 0), 0)]
    samples = tta_samples([(0, 0), (0, 1)], [0.7, 0.45])
    assert samples == [((0, 0), 0), ((0, 1), 0.45)] and isinstance(samples[1][1], float)


def test_visit_table_sums_revisits():
    patches, visits, counts = visit_table(np.array([5, 3, 5, 5]), np.array([0.0, 1.0, 0.5, 0.0]))
    assert patches.tolist() == [3, 5] and visits.tolist() == [1, 3] and counts.tolist() == [1.0, 0.5]


def test_profile_likelihood_by_hand_and_scale_free():
    p, visits, counts = np.array([0.2, 0.6, 0.1]), np.array([1.0, 2.0, 1.0]), np.array([0.0, 1.0, 2.0])
    lam = p + 1e-6
    expected = 1.0 * math.log(lam[1]) + 2.0 * math.log(lam[2]) - 3.0 * math.log((visits * lam).sum())
    assert profile_log_likelihood(p, visits, counts, 0.0) == pytest.approx(expected)
    # the scale is profiled out: a map times a constant explains the detections equally well
    assert profile_log_likelihood(3 * p, visits, counts, 1e-9) == pytest.approx(
        profile_log_likelihood(p, visits, counts, 1e-9), abs=1e-4
    )
    assert profile_log_likelihood(p, visits, np.zeros(3), 0.0) == 0.0  # no detections, no information


def _problem(seed=0, m=12, k=3):
    rng = np.random.default_rng(seed)
    z0, basis = rng.normal(size=m), rng.normal(size=(m, k))
    visits = rng.integers(1, 3, size=m).astype(float)
    counts = np.where(rng.random(m) < 0.3, rng.random(m) * 2, 0.0)
    counts[0] = 1.0
    return z0, basis, visits, counts


def test_readout_gradient_and_hessian_match_finite_differences():
    z0, basis, visits, counts = _problem()
    beta = np.array([0.3, -0.2, 0.1])
    value, grad, hess = readout_objective(beta, z0, basis, visits, counts, 0.05, 2.0)
    eps = 1e-6
    for j in range(3):
        e = np.zeros(3)
        e[j] = eps
        vp, gp, _ = readout_objective(beta + e, z0, basis, visits, counts, 0.05, 2.0)
        vm, gm, _ = readout_objective(beta - e, z0, basis, visits, counts, 0.05, 2.0)
        assert (vp - vm) / (2 * eps) == pytest.approx(grad[j], rel=1e-5, abs=1e-7)
        assert np.allclose((gp - gm) / (2 * eps), hess[:, j], rtol=1e-4, atol=1e-6)
    # the objective is the negative profile likelihood plus the prior
    p = 1 / (1 + np.exp(-(z0 + basis @ beta)))
    assert value == pytest.approx(-profile_log_likelihood(p, visits, counts, 0.05) + 1.0 * beta @ beta)


def test_fit_readout_descends_to_a_stationary_point_and_stays_put_without_detections():
    z0, basis, visits, counts = _problem(1)
    beta, gain = fit_readout(z0, basis, visits, counts, 1e-6, 1.0)
    value, grad, _ = readout_objective(beta, z0, basis, visits, counts, 1e-6, 1.0)
    start, _, _ = readout_objective(np.zeros(3), z0, basis, visits, counts, 1e-6, 1.0)
    assert gain == pytest.approx(start - value) and gain > 0 and np.abs(grad).max() < 1e-5
    # a stronger prior (a tighter trust region) moves less
    tight, _ = fit_readout(z0, basis, visits, counts, 1e-6, 100.0)
    assert np.linalg.norm(tight) < np.linalg.norm(beta)
    zero, gain0 = fit_readout(z0, basis, visits, np.zeros_like(counts), 1e-6, 1.0)
    assert np.allclose(zero, 0.0) and gain0 == 0.0
