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
