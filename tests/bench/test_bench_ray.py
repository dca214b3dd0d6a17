"""`searchtta bench --backend ray`: the same per-episode figures as the local process pool.

Ray runs locally with 2 CPUs on 127.0.0.1; every test shuts it down and checks that no Ray
process it started is left behind.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import time
from pathlib import Path

import pytest

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # loopback only; before ray loads
ray = pytest.importorskip("ray")

from onboard.bench.avs import find_data_dir  # noqa: E402
from onboard.bench.cli import run_bench  # noqa: E402
from onboard.bench.suites import BenchOptions  # noqa: E402
from onboard.cli import main  # noqa: E402
from onboard.errors import UserError  # noqa: E402

RUN_KEYS = ("wall_s",)  # the only summary value allowed to differ between backends


def _descendants() -> set[int]:
    """Live (non-zombie) descendants of this process, from /proc."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if fields[0] != "Z":
            children.setdefault(int(fields[1]), []).append(int(d.name))
    out, todo = set(), [os.getpid()]
    while todo:
        for c in children.get(todo.pop(), []):
            out.add(c)
            todo.append(c)
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()[:120]
    except OSError:
        return "?"


def _assert_no_ray_left(before: set[int]) -> None:
    assert not ray.is_initialized()
    deadline = time.monotonic() + 30
    while (left := _descendants() - before) and time.monotonic() < deadline:
        time.sleep(0.2)
    named = {pid: _cmdline(pid) for pid in sorted(left)}
    for pid in left:  # never leave them to the next test, even when failing
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
    assert not left, f"processes left behind: {named}"


@pytest.fixture
def no_leftovers():
    """Ray is down after the test and none of its processes survive. The local process pool's
    forkserver (and multiprocessing's resource tracker) serve every bench of this process until it
    exits, so they are started before the snapshot: they are not Ray's."""
    from multiprocessing import forkserver

    forkserver.ensure_running()
    before = _descendants()
    try:
        yield
    finally:
        if ray.is_initialized():
            ray.shutdown()
        _assert_no_ray_left(before)


@pytest.fixture
def local_ray(no_leftovers):
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    node = ray.nodes()[0]["NodeManagerAddress"]
    assert node == "127.0.0.1"
    yield
    ray.shutdown()


def _compare(opts: BenchOptions, n: int) -> tuple[dict, list]:
    local, local_rows = run_bench(opts, n, workers=2, quiet=True)
    remote, remote_rows = run_bench(opts, n, workers=None, quiet=True, backend="ray")
    assert remote_rows == local_rows  # every per-episode figure, in episode order
    assert list(remote) == list(local)  # the same JSON keys, in the same order
    assert {k: v for k, v in remote.items() if k not in RUN_KEYS} == {
        k: v for k, v in local.items() if k not in RUN_KEYS
    }
    assert remote["workers"] == 2 and len(remote_rows) == n
    return local, local_rows


def test_synth_ray_matches_local(local_ray):
    opts = BenchOptions(suite="synth", split="out", planner="is", budget=48)
    summary, rows = _compare(opts, 12)
    assert len({r["found"] for r in rows}) > 1  # the episodes differ: the comparison means something
    assert summary["rmse_first"] is not None


def test_synth_tta_ray_matches_local(local_ray):
    opts = BenchOptions(suite="synth", split="in", planner="is", budget=48, tta=True, extra={"last_k": 1})
    summary, _ = _compare(opts, 6)
    assert summary["tta"] is True and "tta_scope" in summary


def test_avs_gt_ray_matches_local(local_ray):
    try:
        find_data_dir()
    except UserError as exc:
        pytest.skip(str(exc))
    opts = BenchOptions(suite="avs-gt", split="gt", planner="is", budget=48)
    summary, _ = _compare(opts, 12)
    assert summary["found_pct"] <= summary["path_free_bound_pct"]


def test_cli_starts_and_stops_its_own_ray(tmp_path, capsys, no_leftovers):
    common = ["bench", "--suite", "synth", "--planner", "is", "--budget", "32", "--episodes", "6", "--quiet"]
    assert main([*common, "--workers", "2", "--json", str(tmp_path / "l.json")]) == 0
    assert main([*common, "--backend", "ray", "--workers", "2", "--json", str(tmp_path / "r.json")]) == 0
    assert not ray.is_initialized()  # the bench shut down the instance it started
    local = json.loads((tmp_path / "l.json").read_text())
    remote = json.loads((tmp_path / "r.json").read_text())
    local.pop("wall_s"), remote.pop("wall_s")
    assert remote == local
    assert (tmp_path / "r.csv").read_text() == (tmp_path / "l.csv").read_text()
    capsys.readouterr()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize(
    "extra,msg",
    [
        (["--backend", "ray", "--address", "127.0.0.1:{port}"], "cannot reach the Ray cluster at 127.0.0.1:"),
        (["--backend", "ray", "--address", "nonsense"], "expected HOST:PORT"),
        (["--address", "127.0.0.1:6379"], "needs --backend ray"),
    ],
)
def test_bad_address_is_one_line(capsys, no_leftovers, extra, msg):
    argv = ["bench", "--suite", "synth", "--planner", "is", "--budget", "8", "--episodes", "2", "--quiet"]
    extra = [a.format(port=_free_port()) for a in extra]
    assert main([*argv, *extra]) == 2
    err = capsys.readouterr().err
    assert msg in err and len(err.strip().splitlines()) == 1


def test_a_run_cut_short_resumes_on_ray_with_the_local_figures(tmp_path, monkeypatch, no_leftovers):
    """The journal serves both backends: a local run interrupted after 3 episodes, resumed with
    --backend ray, writes the CSV of one uninterrupted local run."""
    import onboard.bench.cli as bench_cli

    common = ["bench", "--suite", "synth", "--planner", "is", "--budget", "32", "--episodes", "6", "--quiet"]
    assert main([*common, "--workers", "1", "--json", str(tmp_path / "whole.json")]) == 0
    real = bench_cli.run_one

    def cut(ep, opts):
        if ep.index == 3:
            raise KeyboardInterrupt
        return real(ep, opts)

    monkeypatch.setattr(bench_cli, "run_one", cut)
    assert main([*common, "--workers", "1", "--json", str(tmp_path / "cut.json")]) == 130
    monkeypatch.setattr(bench_cli, "run_one", real)
    resumed = [
        *common,
        "--backend",
        "ray",
        "--workers",
        "2",
        "--resume",
        "--json",
        str(tmp_path / "cut.json"),
    ]
    assert main(resumed) == 0
    assert (tmp_path / "cut.csv").read_text() == (tmp_path / "whole.csv").read_text()
    assert json.loads((tmp_path / "cut.json").read_text())["resumed_episodes"] == 3
    assert not list(tmp_path.glob("*.journal.jsonl"))
