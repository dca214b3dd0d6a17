"""The attention policy: reference key names and shapes (strict load of a reference-format
checkpoint), and the neighbour-gather encoder equal to the reference's dense masked attention."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from onboard.planners.attention_policy import MASK_FILL, PolicyNet, load_reference_checkpoint
from onboard.planners.rl import node_cell, node_features, observation, reference_slot_table, slot_table

N = 24


def _dense_mha(m, q, kv, mask=None):
    """The reference MultiHeadAttention, written out densely: (heads, B, Q, K) scores, masked fill."""
    Q = torch.einsum("bqe,hed->hbqd", q, m.w_query)
    K = torch.einsum("bke,hed->hbkd", kv, m.w_key)
    V = torch.einsum("bke,hed->hbkd", kv, m.w_value)
    U = m.norm_factor * Q @ K.transpose(2, 3)
    if mask is not None:
        U = U.masked_fill(mask[None] > 0, -1e8)
    heads = torch.softmax(U, dim=-1) @ V  # (h, B, Q, d)
    return torch.einsum("hbqd,hde->bqe", heads, m.w_out)


def _reference_forward(net, nodes, current, slot_nodes, slot_mask):
    """The reference PolicyNet.forward with its dense edge mask (1 = not a neighbour)."""
    edge_mask = torch.ones(N * N, N * N)
    for i in range(N * N):
        r, c = node_cell(i, N)
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                if (dr, dc) != (0, 0) and 0 <= r + dr < N and 0 <= c + dc < N:
                    edge_mask[i, (c + dc) * N + r + dr] = 0
    h = net.initial_embedding(nodes)
    for layer in net.encoder.layers:
        a = _dense_mha(layer.multiHeadAttention, layer.normalization1(h), layer.normalization1(h), edge_mask)
        h = h + a
        h = h + layer.feedForward(layer.normalization2(h))
    b = torch.arange(len(current))
    cur = h[b, current][:, None]
    dec = net.decoder.layers[0]
    d = cur + _dense_mha(dec.multiHeadAttention, dec.normalization1(cur), dec.normalization1(h))
    d = d + dec.feedForward(dec.normalization2(d))
    q = net.current_embedding(torch.cat((d, cur), -1)) @ net.pointer.w_query
    k = h[b[:, None], slot_nodes] @ net.pointer.w_key
    u = 10 * torch.tanh((q @ k.transpose(1, 2)).squeeze(1) / math.sqrt(128))
    u = u.masked_fill(~slot_mask, -1e8)
    return torch.log_softmax(u, -1)


def _random_obs(rng, cells):
    obs = []
    for cell in cells:
        visited = rng.random((N, N)) < 0.2
        obs.append(observation(rng.random((N, N)), visited, cell))
    return {k: torch.from_numpy(np.concatenate([o[k] for o in obs])) for k in obs[0]}


def test_state_dict_has_reference_names_and_shapes():
    sd = PolicyNet().state_dict()
    assert sd["encoder.layers.0.multiHeadAttention.w_query"].shape == (8, 128, 16)
    assert sd["encoder.layers.5.multiHeadAttention.w_out"].shape == (8, 16, 128)
    assert sd["encoder.layers.3.feedForward.0.weight"].shape == (512, 128)
    assert sd["encoder.layers.3.feedForward.2.weight"].shape == (128, 512)
    assert sd["encoder.layers.0.normalization1.normalizer.weight"].shape == (128,)
    assert sd["decoder.layers.0.normalization2.normalizer.bias"].shape == (128,)
    assert sd["initial_embedding.weight"].shape == (128, 4)
    assert sd["current_embedding.weight"].shape == (128, 256)
    assert sd["pointer.w_query"].shape == (128, 128) and sd["pointer.w_key"].shape == (128, 128)
    assert "encoder.layers.6.multiHeadAttention.w_query" not in sd
    assert not any(k.startswith("nbr") for k in sd)  # graph constants are not checkpoint keys
    assert len(sd) == 2 + 2 + 7 * 12 + 2  # embeddings, 6 encoder + 1 decoder layers, pointer


def test_reference_format_checkpoint_loads_strict(tmp_path):
    torch.manual_seed(1)
    src = PolicyNet()
    path = tmp_path / "avs_rl_policy.pth"
    torch.save({"policy_model": src.state_dict(), "episode": 123}, path)  # the reference's layout
    net = load_reference_checkpoint(path)
    for k, v in src.state_dict().items():
        assert torch.equal(net.state_dict()[k], v)
    bad = dict(src.state_dict())
    bad.pop("pointer.w_key")
    torch.save({"policy_model": bad}, path)
    with pytest.raises(RuntimeError, match="pointer.w_key"):
        load_reference_checkpoint(path)
    torch.save({"model": src.state_dict()}, path)
    with pytest.raises(ValueError, match="policy_model"):
        load_reference_checkpoint(path)


def test_matches_dense_reference_forward():
    torch.manual_seed(0)
    net = PolicyNet().eval()
    rng = np.random.default_rng(0)
    cells = [(0, 0), (0, 23), (23, 0), (23, 23), (0, 7), (12, 23), (5, 9), (17, 3)]
    obs = _random_obs(rng, cells)
    with torch.no_grad():
        ours = net(**obs)
        ref = _reference_forward(net, **obs)
    valid = obs["slot_mask"]
    assert torch.allclose(ours[valid], ref[valid], atol=1e-5)
    assert (ours[~valid] < MASK_FILL / 2).all()
    assert torch.equal(ours.argmax(-1), ref.argmax(-1))


def test_node_features_x_major():
    m = np.zeros((N, N))
    m[2, 5] = 0.7  # row 2 (y), col 5 (x)
    visited = np.zeros((N, N), bool)
    visited[4, 1] = True
    m[4, 1] = 0.9
    f = node_features(m, visited)
    assert f.shape == (576, 4) and f.dtype == np.float32
    i = 5 * N + 2
    assert f[i, 2] == pytest.approx(0.7)
    assert f[i, 0] == pytest.approx(117 / 640) and f[i, 1] == pytest.approx(53 / 640)
    j = 1 * N + 4
    assert f[j, 2] == 0 and f[j, 3] == 1  # a visited node's score is 0
    assert f[:, 3].sum() == 1


def test_slot_tables():
    table, valid = slot_table(N)
    c = 5 * N + 7  # row 7, col 5
    assert [node_cell(x, N) for x in table[c]] == [
        (6, 4),
        (6, 5),
        (6, 6),
        (7, 4),
        (7, 6),
        (8, 4),
        (8, 5),
        (8, 6),
    ]
    assert valid[c].all()
    assert valid[0].tolist() == [False, False, False, False, True, False, True, True]  # top-left corner
    rt, ra = reference_slot_table(N)
    # interior: same order, slot 0 masked; corner (0, 0): R, D, DR packed, padded with node 0
    assert (rt[c] == table[c]).all() and not ra[c, 0] and ra[c, 1:].all()
    assert [node_cell(x, N) for x in rt[0, :3]] == [(0, 1), (1, 0), (1, 1)]
    assert ra[0].tolist() == [False, True, True] + [False] * 5
    # node 0 is never entered: from (0, 1), (1, 0) and (1, 1) the slot holding node 0 is masked
    for cell in ((0, 1), (1, 0), (1, 1)):
        i = cell[1] * N + cell[0]
        assert not ra[i][rt[i] == 0].any()


def test_shipped_weights_are_the_shipped_onnx():
    """onboard/assets/policy ships the torch weights the ONNX graph was exported from, so the policy
    can be fine-tuned or re-exported without training it again: they load strict and give the
    graph's moves."""
    from export.policy_onnx import policy_parity
    from onboard.planners.attention_policy import load_safetensors
    from onboard.planners.rl import default_policy_path

    onnx_path = default_policy_path()
    net = load_safetensors(onnx_path.with_suffix(".safetensors"))
    torch.set_num_threads(1)
    result = policy_parity(net, onnx_path, count=100, batch=50)  # the first 92 are the border cells
    assert result["argmax_agree"] == 100
    assert result["max_abs_logp_diff"] <= 2e-5, result  # fp32 through 7 layers (MODEL_CARD.md)
