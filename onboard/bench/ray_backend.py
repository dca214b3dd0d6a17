"""`searchtta bench --backend ray`: the bench's episodes as Ray tasks.

Each task runs a chunk of episodes with the same `suites.run_one` the local process pool calls
(one torch thread per worker process, as the pool's initializer), so the figures are identical to
the local run for the same seeds: every episode is deterministic given (episode, options), and
the results are ordered by episode index before they are aggregated.

Without an address a local Ray instance is started for the run (all cores, or `--workers`),
listening on 127.0.0.1 only, and shut down afterwards; with `--address` (``HOST:PORT`` of a
running cluster's head, ``ray://HOST:PORT`` for Ray Client, or ``auto``) the tasks go to that
cluster, at most `--workers` chunks in flight (default: the cluster's CPUs), and every node needs
this package installed and the suite's data (--data) at the same path.

Ray is imported here only, lazily: the flashed runtime never imports it.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
from collections.abc import Callable, Iterator, Sequence
from types import ModuleType
from typing import TYPE_CHECKING, Any, TypeVar

from onboard.errors import UserError

if TYPE_CHECKING:
    from ray import ObjectRef

    from onboard.bench.avs import Episode
    from onboard.bench.suites import BenchOptions
    from onboard.bench.synth_suite import SynthJob
    from onboard.core.metrics import EpisodeMetrics

    ChunkResult = list[tuple[int, EpisodeMetrics]]  # (episode index, its metrics) per episode

_LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"  # "0": a single-machine instance on loopback
_THREADS_SET = False
S = TypeVar("S")  # what every task of a run shares (put once)
C = TypeVar("C")  # one chunk of work
R = TypeVar("R")  # one chunk's result


def _import_ray() -> ModuleType:
    try:
        import ray
    except ImportError:
        raise UserError(
            '--backend ray needs Ray: pip install "ray>=2.40" (or the extra: pip install -e ".[ray]")'
        ) from None
    return ray


def _run_chunk(opts: BenchOptions, chunk: Sequence[Episode | SynthJob]) -> ChunkResult:
    """Ray task body: run episodes in this worker process, one torch thread (as the local pool)."""
    global _THREADS_SET
    if not _THREADS_SET:
        import torch

        torch.set_num_threads(1)
        _THREADS_SET = True
    from onboard.bench.suites import run_one

    return [(ep.index, run_one(ep, opts)) for ep in chunk]


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Fail in one line, fast, when HOST:PORT (or ray://HOST:PORT) accepts no TCP connection."""
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise UserError(f"--address {address!r}: expected HOST:PORT, ray://HOST:PORT or auto")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise UserError(f"cannot reach the Ray cluster at {address}: {reason}") from None


def _connect(ray: ModuleType, address: str | None, workers: int | None) -> bool:
    """Initialise Ray; True when this call started it (then the caller shuts it down)."""
    if ray.is_initialized():  # a caller's own ray.init(...): use it as it is
        return False
    quiet = {"logging_level": logging.WARNING, "log_to_driver": False}
    if address is None:
        os.environ.setdefault(_LOOPBACK_ENV, "0")  # raylet, GCS and workers inherit it
        try:  # read when the node address is chosen; already imported with ray
            from ray._private import ray_constants

            if os.environ[_LOOPBACK_ENV] == "0":
                ray_constants.ENABLE_RAY_CLUSTER = False
        except (ImportError, AttributeError):
            pass
        # "local": always a new instance for this run, never a cluster found through RAY_ADDRESS
        ray.init(address="local", num_cpus=workers, include_dashboard=False, **quiet)
        return True
    if address not in ("auto", "local"):
        _check_reachable(address)
    try:
        ray.init(address=address, **quiet)
    except Exception as exc:  # ConnectionError, AuthenticationError, version mismatch, ...
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise UserError(f"cannot connect to the Ray cluster at {address}: {first}") from None
    return True


def _cancel(ray: ModuleType, pending: dict[ObjectRef[Any], int]) -> None:
    for ref in pending:
        with contextlib.suppress(Exception):  # already finished or its worker gone: nothing to stop
            ray.cancel(ref, force=True)


@contextlib.contextmanager
def ray_session(
    address: str | None, workers: int | None, task_cpus: int = 1
) -> Iterator[tuple[ModuleType, int]]:
    """Ray, connected (a local instance on 127.0.0.1 without `address`, shut down at the end if this
    call started it), and how many tasks of `task_cpus` CPUs may run at once: `workers` (at most
    the cluster's), else the cluster's CPUs // task_cpus. Shared by the bench and train-policy."""
    if workers is not None and workers <= 0:
        raise UserError(f"--workers must be positive, got {workers}")
    ray = _import_ray()
    started = _connect(ray, address, None if workers is None else workers * task_cpus)
    try:
        fit = max(1, int(ray.cluster_resources().get("CPU", 1)) // task_cpus)
        yield ray, (min(workers, fit) if workers else fit)
    finally:
        if started:
            ray.shutdown()


def run_chunks(
    ray: ModuleType,
    fn: Callable[[S, C], R],
    shared: S,
    chunks: Sequence[C],
    slots: int,
    on_result: Callable[[int, R], None],
    task_cpus: int = 1,
) -> None:
    """fn(shared, chunk) for every chunk as a Ray task, at most `slots` in flight; on_result(chunk
    index, result) as each finishes (in completion order). A task's UserError is re-raised as one;
    on any error or interrupt the tasks still running are cancelled."""
    task = ray.remote(num_cpus=task_cpus, max_retries=0)(fn)
    shared_ref = ray.put(shared)
    pending: dict[ObjectRef[R], int] = {}
    todo = iter(enumerate(chunks))
    try:
        while True:
            while len(pending) < slots and (item := next(todo, None)) is not None:
                pending[task.remote(shared_ref, item[1])] = item[0]
            if not pending:
                break
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                on_result(pending.pop(ref), ray.get(ref))
    except ray.exceptions.RayTaskError as exc:
        _cancel(ray, pending)
        cause = getattr(exc, "cause", None)
        if isinstance(cause, UserError):
            raise UserError(str(cause)) from None
        raise
    except BaseException:  # KeyboardInterrupt included: stop the chunks still running
        _cancel(ray, pending)
        raise


def run_ray(
    opts: BenchOptions,
    eps: Sequence[Episode | SynthJob],
    workers: int | None,
    address: str | None,
    results: dict[int, EpisodeMetrics],
    advance: Callable[[int], None],
) -> int:
    """Run `eps` as Ray tasks into `results` (index -> EpisodeMetrics); returns the worker count."""
    with ray_session(address, workers) as (ray, slots):
        chunk = max(1, len(eps) // (slots * 16))  # as the local pool's chunksize
        chunks = [eps[i : i + chunk] for i in range(0, len(eps), chunk)]

        def take(_: int, done: ChunkResult) -> None:
            for i, m in done:
                results[i] = m
            advance(len(done))

        run_chunks(ray, _run_chunk, opts, chunks, slots, take)
        return slots
