"""LoopLagMonitor: the lag while a TTA update runs and the off-CPU stall count (issue 16).

Only lower bounds on real time are asserted (a 60 ms block cannot end early); nothing here
depends on how fast or loaded the machine is.
"""

from __future__ import annotations

import asyncio
import gc
import time

from onboard.runtime.lag import LoopLagMonitor, stretch_sample, waiting_in_selector

BLOCK_S = 0.060


def _burn_cpu(seconds: float) -> None:
    c0 = time.thread_time()
    while time.thread_time() - c0 < seconds:
        pass


def test_lag_is_attributed_to_the_tta_window_and_off_cpu_stalls_are_told_apart():
    busy = {"now": False}
    monitor = LoopLagMonitor(busy=lambda: busy["now"])

    async def scenario() -> tuple[dict, dict]:
        task = asyncio.create_task(monitor.run())
        await asyncio.sleep(0.05)
        busy["now"] = True  # an update is running: the loop blocks without using CPU
        await asyncio.sleep(0.01)
        time.sleep(BLOCK_S)
        await asyncio.sleep(0.02)
        busy["now"] = False
        await asyncio.sleep(0.02)
        during = monitor.report()
        _burn_cpu(BLOCK_S)  # no update running: the loop blocks computing
        await asyncio.sleep(0.02)
        task.cancel()
        return during, monitor.report()

    during, after = asyncio.run(scenario())
    assert during["loop_lag_tta_max_ms"] >= 1000 * BLOCK_S - 10
    assert during["loop_lag_tta_samples"] >= 2
    assert during["loop_lag_off_cpu_stalls"] >= 1  # the process slept through the stall
    assert during["loop_lag_tta_on_cpu_max_ms"] < during["loop_lag_tta_max_ms"]  # ... and it is told apart
    # The CPU-bound block outside the window raises the overall max and the loop CPU, but neither
    # the TTA-window figure nor the off-CPU count (the process computed through it).
    assert after["loop_lag_tta_max_ms"] == during["loop_lag_tta_max_ms"]
    assert after["loop_cpu_max_ms"] >= 1000 * BLOCK_S - 1
    assert after["loop_lag_off_cpu_stalls"] == during["loop_lag_off_cpu_stalls"]
    assert after["loop_lag_max_ms"] >= 1000 * BLOCK_S - 10
    assert after["loop_lag_tta_on_cpu_max_ms"] == during["loop_lag_tta_on_cpu_max_ms"]


def test_a_cpu_bound_block_while_tta_runs_is_on_cpu_lag():
    busy = {"now": False}
    monitor = LoopLagMonitor(busy=lambda: busy["now"])

    async def scenario() -> dict:
        task = asyncio.create_task(monitor.run())
        await asyncio.sleep(0.02)
        busy["now"] = True
        await asyncio.sleep(0.01)
        _burn_cpu(BLOCK_S)  # our own code computing on the loop while an update runs
        await asyncio.sleep(0.02)
        task.cancel()
        return monitor.report()

    report = asyncio.run(scenario())
    assert report["loop_lag_tta_on_cpu_max_ms"] >= 1000 * BLOCK_S - 10
    assert report["loop_lag_tta_on_cpu_max_ms"] == report["loop_lag_tta_max_ms"]


def test_without_a_busy_probe_no_interval_counts_as_a_tta_window():
    monitor = LoopLagMonitor()

    async def scenario() -> dict:
        task = asyncio.create_task(monitor.run())
        await asyncio.sleep(0.03)
        task.cancel()
        return monitor.report()

    report = asyncio.run(scenario())
    assert report["loop_lag_samples"] > 0
    assert report["loop_lag_tta_samples"] == 0 and report["loop_lag_tta_max_ms"] == 0.0


def _hold_the_loop_here(seconds: float) -> None:
    _burn_cpu(seconds)


def test_what_held_the_loop_is_named_garbage_collections_are_timed():
    monitor = LoopLagMonitor()
    garbage = []

    async def scenario() -> dict:
        task = asyncio.create_task(monitor.run())
        await asyncio.sleep(0.03)
        _hold_the_loop_here(0.120)  # Python code on the loop: the watchdog reads its frame
        await asyncio.sleep(0.03)
        for _ in range(200_000):  # cyclic garbage, collected in the loop thread
            a: list = []
            a.append(a)
            garbage.append(a)
        garbage.clear()
        gc.collect()
        await asyncio.sleep(0.03)
        task.cancel()
        return monitor.report()

    report = asyncio.run(scenario())
    assert report["loop_blocked_stacks"], report
    # Both stretches are kept; which of them was the longer depends on the machine (the garbage
    # loop plus the collection can outlast the 120 ms hold), so the hold is found by its name.
    held = [s for s in report["loop_blocked_stacks"] if "_hold_the_loop_here" in s["stack"]]
    assert held, report["loop_blocked_stacks"]
    assert held[0]["late_ms"] >= 30.0
    assert report["gc_collections"] >= 1
    assert report["gc_loop_max_ms"] > 0.0 and report["gc_max_ms"] >= report["gc_loop_max_ms"]
    assert monitor.gc not in gc.callbacks  # removed when the monitor stops
    assert monitor.watchdog._thread is None


def test_a_late_stretch_keeps_the_code_that_held_the_loop_not_the_selector_after_it():
    """Under load the loop can stay late after the blocking code returned, idling in select until the
    OS runs it; that last sample must not replace the stack that named the code (CI, 2026-12-24)."""
    held = "runtime/test_lag.py:91 _hold_the_loop_here < runtime/test_lag.py:100 scenario"
    idle = "python3.11/selectors.py:468 select < asyncio/base_events.py:1884 _run_once"
    record = stretch_sample(None, 0.04, held)
    record = stretch_sample(record, 0.12, idle)
    assert record == (0.12, held)  # the worst lateness, the code's stack
    assert stretch_sample(None, 0.05, idle) == (0.05, idle)  # only the selector seen: the OS's stall
    assert stretch_sample((0.05, idle), 0.09, held) == (0.09, held)
    assert waiting_in_selector(idle) and not waiting_in_selector(held)
