"""ONNX export of the attention policy: parity with torch on >= 1,000 observations (edge and
corner nodes included), no fp16-overflowing constants, dynamic batch."""

from __future__ import annotations

import numpy as np
import torch

from export.policy_onnx import check_graph_constants, export_policy, parity_observations, policy_parity
from onboard.planners.attention_policy import PolicyNet
from onboard.planners.rl import open_policy


def test_parity_observations_cover_the_border():
    obs = parity_observations(24, 1000)
    assert obs["nodes"].shape == (1000, 576, 4)
    cur = set(obs["current"].tolist())
    for cell in ((0, 0), (0, 23), (23, 0), (23, 23), (0, 11), (11, 23)):
        assert cell[1] * 24 + cell[0] in cur
    assert (~obs["slot_mask"]).any(axis=1).sum() >= 92  # every border cell has masked slots


def test_onnx_matches_torch(tmp_path):
    torch.manual_seed(0)
    torch.set_num_threads(1)
    net = PolicyNet(encoder_layers=1)  # the full depth is checked by export on the shipped policy
    path = export_policy(net, tmp_path / "policy.onnx")
    assert check_graph_constants(path) <= 65504
    result = policy_parity(net, path, count=1000, batch=100)
    assert result["ok"], result
    assert result["argmax_agree"] == 1000 and result["max_abs_logp_diff"] <= 1e-5
    # dynamic batch: one observation at a time gives the same numbers
    obs = parity_observations(24, 3, seed=5)
    sess = open_policy(path)
    one = np.concatenate([sess.run(["logp"], {k: v[i : i + 1] for k, v in obs.items()})[0] for i in range(3)])
    np.testing.assert_allclose(one, sess.run(["logp"], obs)[0], atol=1e-6)
