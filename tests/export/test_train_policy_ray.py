"""export train-policy --backend ray: the rollouts collected as Ray tasks give the same arrays, byte
for byte, as the local collection (expert round and a DAgger round with a learner), and a whole
tiny run on Ray writes the same data files and the same weights as the local run.

Ray runs locally with 2 CPUs on 127.0.0.1 (as tests/bench/test_bench_ray.py) and is shut down
by the fixture.
"""

from __future__ import annotations

import os
import socket

import numpy as np
import pytest

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # loopback only; before ray loads
ray = pytest.importorskip("ray")

from safetensors.numpy import load_file  # noqa: E402

from export.train_policy import TrainConfig, collect_round, main, rollouts, train  # noqa: E402
from onboard.errors import UserError  # noqa: E402

KEYS = ("maps", "trajs", "labels", "first")


@pytest.fixture
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        assert ray.nodes()[0]["NodeManagerAddress"] == "127.0.0.1"
        yield
    finally:
        ray.shutdown()
    assert not ray.is_initialized()


def _tiny(out: str) -> TrainConfig:
    """The smallest run the command allows that still has a DAgger round with a learner."""
    return TrainConfig(
        out=out,
        episodes=3,
        val_episodes=1,
        dagger_rounds=1,
        dagger_episodes=3,
        budget=6,
        steps=2,
        batch=2,
        eval_every=2,
        val_states=4,
        checkpoint_every=1,
    )


def _same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    for k in KEYS:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
        assert a[k].tobytes() == b[k].tobytes(), k


def test_ray_collection_is_byte_identical(local_ray, tmp_path):
    import torch

    from onboard.planners.attention_policy import PolicyNet

    cfg = _tiny(str(tmp_path))
    torch.manual_seed(0)
    net = PolicyNet()
    expert_local = collect_round(cfg, 0, None)
    expert_ray = collect_round(cfg, 0, None, backend="ray")
    _same(expert_local, expert_ray)
    assert expert_local["maps"].shape == (4, 24, 24) and expert_local["trajs"].shape == (4, 7, 2)
    assert len({m.tobytes() for m in expert_local["maps"]}) == 4  # different episodes
    mixed_local = collect_round(cfg, 1, net)
    mixed_ray = collect_round(cfg, 1, net, backend="ray", workers=2)
    _same(mixed_local, mixed_ray)
    assert int(mixed_local["first"]) == 4 and mixed_local["labels"].shape == (3, 6)
    assert ray.is_initialized()  # the caller's instance was used and left running


def test_learner_moves_do_not_depend_on_the_chunking():
    import torch

    from onboard.planners.attention_policy import PolicyNet

    rng = np.random.default_rng(1)
    maps = [rng.random((24, 24)).astype(np.float32) for _ in range(3)]
    starts = [(0, 0), (12, 12), (23, 5)]
    torch.manual_seed(0)
    net = PolicyNet().eval()
    picks = np.random.default_rng(7).random((5, 3)) >= 0.5
    whole = rollouts(maps, [[]] * 3, starts, 5, learner=net, picks=picks)
    for e in range(3):  # each episode alone, with its column of picks
        one = rollouts(maps[e : e + 1], [[]], starts[e : e + 1], 5, learner=net, picks=picks[:, e : e + 1])
        assert one[0].tobytes() == whole[0][e : e + 1].tobytes()
        assert one[1].tobytes() == whole[1][e : e + 1].tobytes()
    default = rollouts(maps, [[]] * 3, starts, 5, learner=net, beta=0.5, seed=7)  # the same draws
    assert default[0].tobytes() == whole[0].tobytes()


def test_whole_run_on_ray_matches_local(tmp_path):
    say = lambda *_: None  # noqa: E731
    local = _tiny(str(tmp_path / "local"))
    remote = _tiny(str(tmp_path / "ray"))
    log_l = train(local, say=say)
    log_r = train(remote, say=say, backend="ray", workers=2)  # its own local instance
    assert not ray.is_initialized()  # started and shut down by the run
    for r in (0, 1):
        a = np.load(tmp_path / "local" / f"data_{r}.npz")
        b = np.load(tmp_path / "ray" / f"data_{r}.npz")
        _same({k: a[k] for k in KEYS}, {k: b[k] for k in KEYS})
    wl = load_file(str(tmp_path / "local" / "policy.safetensors"))
    wr = load_file(str(tmp_path / "ray" / "policy.safetensors"))
    assert wl.keys() == wr.keys() and all(wl[k].tobytes() == wr[k].tobytes() for k in wl)
    assert log_l["loss"] == log_r["loss"]
    assert [c["backend"] for c in log_r["collect"]] == ["ray", "ray"]
    assert [c["round"] for c in log_l["collect"]] == [0, 1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_backend_arguments_are_checked(tmp_path, capsys):
    with pytest.raises(UserError, match="needs --backend ray"):
        collect_round(_tiny(str(tmp_path)), 0, None, address="127.0.0.1:6379")
    with pytest.raises(UserError, match="local or ray"):
        collect_round(_tiny(str(tmp_path)), 0, None, backend="dask")
    with pytest.raises(UserError, match="needs --backend ray"):
        main(["--out", str(tmp_path), "--workers", "2"])
    with pytest.raises(UserError, match="cannot reach the Ray cluster"):
        # a port nothing listens on: one line, before any episode is flown
        main(["--out", str(tmp_path), "--backend", "ray", "--address", f"127.0.0.1:{_free_port()}"])
    assert not ray.is_initialized()
    assert not (tmp_path / "data_0.npz").exists()
