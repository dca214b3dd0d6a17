"""The SPPP likelihood with a known false-positive intensity (core.sppp.poisson_log_likelihood)."""

import numpy as np
import pytest

from onboard.core.sppp import poisson_log_likelihood, profile_log_likelihood

RNG = np.random.default_rng(0)
P, Q = RNG.random(30), RNG.random(30)
VISITS = RNG.integers(1, 3, size=30).astype(float)
COUNTS = np.zeros(30)
COUNTS[[3, 7, 11]] = [1.0, 0.6, 2.0]


def _brute(p, f):
    kappa = np.linspace(0.0, 10.0, 400001)[:, None]
    ll = (COUNTS * np.log(kappa * p + f)).sum(axis=1) - kappa[:, 0] * float((VISITS * p).sum())
    return float(ll.max())


def test_without_false_positives_the_gain_is_the_scale_free_one():
    gain = poisson_log_likelihood(P, VISITS, COUNTS, 0.0) - poisson_log_likelihood(Q, VISITS, COUNTS, 0.0)
    expected = profile_log_likelihood(P, VISITS, COUNTS, 0.0) - profile_log_likelihood(Q, VISITS, COUNTS, 0.0)
    assert gain == pytest.approx(expected, rel=1e-3)  # to the 1e-6 floor of the scale-free form


@pytest.mark.parametrize("f", [0.005, 0.05])
def test_the_target_scale_is_maximised_out(f):
    assert poisson_log_likelihood(P, VISITS, COUNTS, f) == pytest.approx(_brute(P, f), abs=1e-6)


def test_false_positives_flatten_the_gain_and_can_explain_everything():
    """A detection where the map says little costs less with a false-positive intensity; with an
    intensity far above what the detections need, every map explains them alike (kappa = 0)."""
    lone = np.zeros(30)
    lone[int(np.argmin(P))] = 1.0
    naive = poisson_log_likelihood(Q, VISITS, lone, 0.0) - poisson_log_likelihood(P, VISITS, lone, 0.0)
    robust = poisson_log_likelihood(Q, VISITS, lone, 0.002) - poisson_log_likelihood(P, VISITS, lone, 0.002)
    assert 0 < robust < naive
    big = 10.0  # false positives per visit: far more than the one detection needs
    assert poisson_log_likelihood(Q, VISITS, lone, big) == pytest.approx(
        poisson_log_likelihood(P, VISITS, lone, big)
    )
    assert poisson_log_likelihood(P, VISITS, np.zeros(30), 0.1) == 0.0  # no detections, no information
