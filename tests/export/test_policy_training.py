"""export train-policy: a tiny run end to end (expert data, a DAgger round, checkpoints in
safetensors, resume continuing the same run), and the CLI's --help and bad input."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from safetensors.torch import load_file

from export.train_policy import TrainConfig, lr_at, rollouts, train
from onboard.core.episode import MOVES_8


def test_expert_rollout_labels_are_the_moves_taken():
    rng = np.random.default_rng(0)
    maps = [rng.random((24, 24)).astype(np.float32) for _ in range(2)]
    trajs, labels = rollouts(maps, [[], []], [(0, 0), (23, 12)], budget=12)
    assert trajs.shape == (2, 13, 2) and labels.shape == (2, 12)
    for e in range(2):
        for t in range(12):  # expert only: every move is the expert's label, and on the grid
            d = tuple(int(v) for v in trajs[e, t + 1] - trajs[e, t])
            assert d == MOVES_8[labels[e, t]]
    assert trajs.min() >= 0 and trajs.max() <= 23


def test_tiny_run_checkpoints_and_resumes(tmp_path):
    cfg = TrainConfig(
        out=str(tmp_path),
        episodes=2,
        val_episodes=1,
        dagger_rounds=1,
        dagger_episodes=1,
        budget=6,
        steps=2,
        batch=2,
        eval_every=2,
        val_states=4,
        checkpoint_every=1,
    )
    log = train(cfg, say=lambda *_: None)
    assert log["step"] == [1, 2] and len(log["val_acc"]) == 1
    assert (tmp_path / "data_0.npz").exists() and (tmp_path / "data_1.npz").exists()
    weights = load_file(str(tmp_path / "checkpoint" / "weights.safetensors"))
    assert "encoder.layers.5.multiHeadAttention.w_query" in weights
    optim = load_file(str(tmp_path / "checkpoint" / "optim.safetensors"))
    assert "pointer.w_key::exp_avg" in optim
    cfg.steps = 3
    log = train(cfg, resume=True, say=lambda *_: None)
    assert log["step"] == [1, 2, 3]
    assert json.loads((tmp_path / "checkpoint" / "state.json").read_text())["step"] == 3
    assert (tmp_path / "rl_training_curve.png").stat().st_size > 1000


def test_learning_rate_schedule():
    cfg = TrainConfig(out="", steps=100, warmup=10, lr=1e-3)
    assert lr_at(0, cfg) == pytest.approx(1e-4)
    assert lr_at(9, cfg) == pytest.approx(1e-3)
    assert lr_at(100, cfg) == pytest.approx(1e-4)


def test_cli_help_and_bad_input(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "onboard.cli", "export", "train-policy", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0 and "DAgger" in out.stdout and "--resume" in out.stdout
    bad = subprocess.run(
        [
            sys.executable,
            "-m",
            "onboard.cli",
            "export",
            "train-policy",
            "--out",
            str(tmp_path),
            "--beta",
            "2",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode != 0 and "--beta" in (bad.stderr + bad.stdout)
