"""Loop-lag monitor: how long the asyncio loop was blocked, measured on the real clock.

A task sleeps a fixed short interval and measures how late it wakes up. Any stretch in which
the loop ran something without yielding (a slow callback, GIL contention with the TTA worker)
shows up as overshoot. It always uses real time, whatever Clock the mission runs on, because a
blocked loop is a real-time problem (telemetry and commands stall).

For the worst samples it also records the CPU time the loop thread and the whole process used
in that stretch, which tells the causes apart: loop CPU ~ lag means our own code blocked;
process CPU ~ lag with little loop CPU means another of our threads held the GIL; both far below
the lag means the OS ran other processes (a shared or overloaded machine). `loop_cpu_max_ms`
is the most CPU the loop thread used within one interval over the whole run: the longest
stretch our own loop code blocked, whatever the machine's load.

Two more figures answer "did the TTA update hold the loop off?" (issue 16):
- `loop_lag_tta_max_ms`: the worst lag over the intervals in which a TTA update was running in
  the worker (`busy()` true at either end of the interval);
- `loop_lag_off_cpu_stalls`: intervals more than OFF_CPU_STALL_S late in which the whole process
  used under OFF_CPU_FRACTION of the lateness in CPU: no thread of ours computed (nor held the
  GIL computing). Either a blocking call waited (I/O, a lock) or the kernel - on a virtual
  machine, the hypervisor - did not run the process. On this project's 2-vCPU development VM,
  stalls of 20-65 ms happen under CPU load with no TTA running, and in a bare asyncio probe
  that does nothing else (`python -m onboard.tools.loop_lag_bench`, docs/profiles.md).
- `loop_lag_tta_on_cpu_max_ms`: the TTA-window maximum without the off-CPU stalls - how long our
  own threads (the loop, or the worker holding the GIL) held the loop off while an update ran.

What held the loop, when it is held (to find a blocker rather than guess at it):
- `gc_max_ms` / `gc_loop_max_ms`: the longest garbage collection during the flight, in any
  thread / in the loop thread (the collector holds the GIL, so either stops the loop), timed
  through `gc.callbacks`;
- `loop_blocked_stacks`: for the worst stretches in which the loop did not wake on time, the loop
  thread's innermost Python frames, read by a watchdog thread (`BlockerWatchdog`) while it was
  still late - the code that kept it. A C call that holds the GIL shows the frame that called it.
"""

from __future__ import annotations

import gc
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from onboard.clock import RealClock
from onboard.periods import LAG_INTERVAL_S as INTERVAL_S

WORST_KEPT = 5
OFF_CPU_STALL_S = 0.020  # a stall worth classifying
OFF_CPU_FRACTION = 0.2  # process CPU below this share of the lateness: the process was not running
WATCH_PERIOD_S = 0.010  # how often the watchdog looks whether the loop is late
WATCH_LATE_S = 0.030  # late by more than this: record what the loop thread is running
STACK_FRAMES = 4  # innermost frames kept per blocked stretch


class GcTimer:
    """Times every garbage collection while installed (`gc.callbacks`), per thread."""

    def __init__(self) -> None:
        self.max_s = 0.0
        self.loop_max_s = 0.0
        self.count = 0
        self._t0: dict[int, float] = {}
        self._loop_thread = threading.get_ident()

    def __call__(self, phase: str, info: dict[str, int]) -> None:
        tid = threading.get_ident()
        if phase == "start":
            self._t0[tid] = time.perf_counter()
            return
        t0 = self._t0.pop(tid, None)
        if t0 is None:
            return
        dt = time.perf_counter() - t0
        self.count += 1
        self.max_s = max(self.max_s, dt)
        if tid == self._loop_thread:
            self.loop_max_s = max(self.loop_max_s, dt)

    def install(self) -> None:
        self._loop_thread = threading.get_ident()
        if self not in gc.callbacks:
            gc.callbacks.append(self)

    def remove(self) -> None:
        if self in gc.callbacks:
            gc.callbacks.remove(self)


class BlockerWatchdog:
    """A daemon thread that, while the loop is late to wake, records the loop thread's stack.

    The monitor tells it when the loop is due (`due`); every WATCH_PERIOD_S it checks, and when
    the loop is more than WATCH_LATE_S overdue it keeps the loop thread's innermost frames
    (the stretch's worst lateness and the last stack that was running code), the WORST_KEPT
    worst. A sample of the loop waiting in its selector says only that the OS has not run it
    yet, so it does not replace a stack of code that held the loop earlier in the stretch.
    """

    def __init__(self) -> None:
        self.due = float("inf")
        self.blocked: list[tuple[float, str]] = []
        self._loop_thread = threading.get_ident()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._loop_thread = threading.get_ident()
        self._stop.clear()
        self._thread = threading.Thread(target=self._watch, name="loop-watchdog", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None

    def _watch(self) -> None:
        current: tuple[float, str] | None = None
        while not self._stop.wait(WATCH_PERIOD_S):
            late = time.perf_counter() - self.due
            if late > WATCH_LATE_S:
                frame = sys._current_frames().get(self._loop_thread)
                current = stretch_sample(current, late, _innermost(frame))
            elif current is not None:
                self.blocked = sorted([*self.blocked, current], reverse=True)[:WORST_KEPT]
                current = None


def stretch_sample(current: tuple[float, str] | None, late: float, stack: str) -> tuple[float, str]:
    """A late stretch's record after one more sample: its lateness now, and the new stack unless
    that is the loop idling in its selector while an earlier sample caught code holding it."""
    if current is not None and waiting_in_selector(stack) and not waiting_in_selector(current[1]):
        return late, current[1]
    return late, stack


def waiting_in_selector(stack: str) -> bool:
    """The loop thread's innermost frame is the selector's wait (selectors.py): the loop was idle,
    and its lateness is the OS's (the process was not scheduled), not code on the loop."""
    return stack.split(" < ", 1)[0].split(":", 1)[0].endswith("selectors.py")


def _innermost(frame: Any) -> str:
    parts: list[str] = []
    while frame is not None and len(parts) < STACK_FRAMES:
        code = frame.f_code
        where = "/".join(code.co_filename.split("/")[-2:])
        parts.append(f"{where}:{frame.f_lineno} {code.co_name}")
        frame = frame.f_back
    return " < ".join(parts)


class LoopLagMonitor:
    def __init__(self, interval_s: float = INTERVAL_S, busy: Callable[[], bool] | None = None) -> None:
        self.interval_s = interval_s
        self.busy = busy  # is a TTA update running now? (TTAScheduler.busy)
        self.max_lag_tta_s = 0.0
        self.max_lag_tta_on_cpu_s = 0.0  # ... over the TTA intervals that were not off-CPU stalls
        self.samples_tta = 0
        self.off_cpu_stalls = 0
        self.max_lag_s = 0.0
        self.samples = 0
        self.over_50ms = 0
        self.max_loop_cpu_s = 0.0  # most CPU the loop thread itself used within one interval
        self._sum = 0.0
        self._clock = RealClock()
        self.worst: list[tuple[float, float, float, float]] = []  # lag, wall, loop cpu, process cpu
        self.gc = GcTimer()
        self.watchdog = BlockerWatchdog()

    async def run(self) -> None:
        self.gc.install()
        self.watchdog.start()
        try:
            await self._measure()
        finally:
            self.watchdog.stop()
            self.gc.remove()

    async def _measure(self) -> None:
        while True:
            busy_start = self.busy is not None and self.busy()
            t0, c0, p0 = time.perf_counter(), time.thread_time(), time.process_time()
            self.watchdog.due = t0 + self.interval_s
            await self._clock.sleep(self.interval_s)
            lag = max(0.0, time.perf_counter() - t0 - self.interval_s)
            loop_cpu = time.thread_time() - c0
            process_cpu = time.process_time() - p0
            off_cpu = lag > OFF_CPU_STALL_S and process_cpu < OFF_CPU_FRACTION * lag
            self.off_cpu_stalls += off_cpu
            if busy_start or (self.busy is not None and self.busy()):
                self.samples_tta += 1
                self.max_lag_tta_s = max(self.max_lag_tta_s, lag)
                if not off_cpu:
                    self.max_lag_tta_on_cpu_s = max(self.max_lag_tta_on_cpu_s, lag)
            self.max_loop_cpu_s = max(self.max_loop_cpu_s, loop_cpu)
            self.samples += 1
            self._sum += lag
            self.max_lag_s = max(self.max_lag_s, lag)
            self.over_50ms += lag > 0.05
            if len(self.worst) < WORST_KEPT or lag > self.worst[-1][0]:
                sample = (lag, time.time(), loop_cpu, process_cpu)
                self.worst = sorted([*self.worst, sample], reverse=True)[:WORST_KEPT]

    @property
    def mean_lag_s(self) -> float:
        return self._sum / self.samples if self.samples else 0.0

    def report(self) -> dict[str, Any]:
        return {
            "loop_lag_max_ms": round(1000.0 * self.max_lag_s, 3),
            "loop_lag_mean_ms": round(1000.0 * self.mean_lag_s, 3),
            "loop_lag_samples": self.samples,
            "loop_lag_over_50ms": self.over_50ms,
            "loop_cpu_max_ms": round(1000.0 * self.max_loop_cpu_s, 3),
            "loop_lag_tta_max_ms": round(1000.0 * self.max_lag_tta_s, 3),
            "loop_lag_tta_on_cpu_max_ms": round(1000.0 * self.max_lag_tta_on_cpu_s, 3),
            "loop_lag_tta_samples": self.samples_tta,
            "loop_lag_off_cpu_stalls": self.off_cpu_stalls,
            "gc_max_ms": round(1000.0 * self.gc.max_s, 3),
            "gc_loop_max_ms": round(1000.0 * self.gc.loop_max_s, 3),
            "gc_collections": self.gc.count,
            "loop_blocked_stacks": [
                {"late_ms": round(1000 * late, 1), "stack": stack} for late, stack in self.watchdog.blocked
            ],
            "loop_lag_worst": [
                {
                    "ms": round(1000 * lag, 3),
                    "wall": round(t, 4),
                    "loop_cpu_ms": round(1000 * c, 3),
                    "process_cpu_ms": round(1000 * p, 3),
                }
                for lag, t, c, p in self.worst
            ],
        }
