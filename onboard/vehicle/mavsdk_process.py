"""Process-wide set-up for MAVSDK 4.x: the event loop's executor and MAVSDK's own log.

Blocking MAVSDK calls (arm, takeoff, ...) run in the loop's default executor, and a failing
command holds a thread ~2 s; Python's default pool (min(32, cores + 4): 6 threads on 2 cores)
would let a few refused commands starve the telemetry getters, so the pool is sized explicitly.
"""

from __future__ import annotations

import asyncio
import logging
import weakref
from concurrent.futures import ThreadPoolExecutor

_EXECUTORS: weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, ThreadPoolExecutor] = (
    weakref.WeakKeyDictionary()
)


def size_default_executor(threads: int) -> None:
    loop = asyncio.get_running_loop()
    if loop not in _EXECUTORS:  # once per loop: replacing it again would leak the old pool
        _EXECUTORS[loop] = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="mavsdk")
        loop.set_default_executor(_EXECUTORS[loop])


def route_mavsdk_log() -> None:
    """MAVSDK's log -> Python logging ("mavsdk") instead of stdout."""
    from mavsdk.logging import LogLevel, log_subscribe

    levels = {LogLevel.DEBUG: logging.DEBUG, LogLevel.INFO: logging.INFO, LogLevel.WARN: logging.WARNING}
    mlog = logging.getLogger("mavsdk")

    def forward(level: LogLevel, msg: str, _file: str, _line: int) -> bool:
        mlog.log(levels.get(level, logging.ERROR), "%s", msg)
        return True  # handled: MAVSDK prints nothing itself

    log_subscribe(forward)
