"""The companion computer's health for the ground station: CPU load per core, temperatures where
the board reports them, memory and storage, as the fields of MAVLink's ONBOARD_COMPUTER_STATUS.

Read from Linux's /proc and /sys (a Jetson reports its thermal zones and GPU load there; a VM
often has no thermal zone, and then the temperatures are sent as unused). `root` lets tests
point it at a fake tree.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

U8_UNUSED, I8_UNUSED, I16_UNUSED, U32_UNUSED = 255, 127, 32767, 0xFFFFFFFF
CPU_SLOTS, TEMP_SLOTS = 8, 8
# Jetson: the integrated GPU's load in 0.1 %
GPU_LOAD_FILES = ("sys/devices/gpu.0/load", "sys/devices/platform/gpu.0/load")


class BoardStatus:
    def __init__(self, root: Path = Path("/"), storage_path: Path | None = None) -> None:
        self.root = Path(root)
        self.storage_path = storage_path
        self._prev: list[tuple[int, int]] | None = None  # (busy, total) jiffies per core
        self._t0 = time.monotonic()

    def _read(self, rel: str | Path) -> str | None:
        try:
            return (self.root / rel).read_text()
        except OSError:
            return None

    def cpu_load_pct(self) -> list[int]:
        """Per-core load since the previous call (the first call: since boot), in %."""
        text = self._read("proc/stat") or ""
        cores = []
        for line in text.splitlines():
            parts = line.split()
            if parts and parts[0].startswith("cpu") and parts[0] != "cpu":
                v = [int(x) for x in parts[1:]]
                idle = v[3] + (v[4] if len(v) > 4 else 0)  # idle + iowait
                cores.append((sum(v) - idle, sum(v)))
        prev, self._prev = self._prev, cores
        out = []
        for i, (busy, total) in enumerate(cores):
            b0, t0 = prev[i] if prev is not None and i < len(prev) else (0, 0)
            dt = total - t0
            out.append(int(round(100.0 * (busy - b0) / dt)) if dt > 0 else 0)
        return out

    def temperatures_c(self) -> tuple[int | None, list[int]]:
        """(board, cores): thermal zones whose type names a CPU are the cores; the board is one
        named board / SoC / tegra, else the hottest zone. None / [] where the board reports none."""
        base = self.root / "sys/class/thermal"
        board, cores, hottest = None, [], None
        try:
            zones = sorted(base.glob("thermal_zone*"))
        except OSError:
            zones = []
        for z in zones:
            kind = (self._read(z / "type") or "").strip().lower()  # z is absolute: root / z == z
            raw = (self._read(z / "temp") or "").strip()
            try:
                c = int(round(int(raw) / 1000.0))
            except ValueError:
                continue
            hottest = c if hottest is None else max(hottest, c)
            if "cpu" in kind:
                cores.append(c)
            elif board is None and any(w in kind for w in ("board", "soc", "tegra", "pch", "acpitz")):
                board = c
        return (board if board is not None else hottest), cores[:TEMP_SLOTS]

    def memory_mib(self) -> tuple[int, int] | None:
        """(used, total) MiB from /proc/meminfo (used = total - available)."""
        info = {}
        for line in (self._read("proc/meminfo") or "").splitlines():
            key, _, rest = line.partition(":")
            if rest.strip():
                info[key] = int(rest.split()[0])  # kB
        if "MemTotal" not in info:
            return None
        avail = info.get("MemAvailable", info.get("MemFree", 0))
        return (info["MemTotal"] - avail) // 1024, info["MemTotal"] // 1024

    def storage_mib(self) -> tuple[int, int] | None:
        if self.storage_path is None:
            return None
        try:
            st = os.statvfs(self.storage_path)
        except OSError:
            return None
        total = st.f_blocks * st.f_frsize
        return (total - st.f_bavail * st.f_frsize) // 2**20, total // 2**20

    def gpu_load_pct(self) -> int | None:
        for rel in GPU_LOAD_FILES:
            raw = self._read(rel)
            if raw is not None:
                try:
                    return int(round(int(raw.strip()) / 10.0))
                except ValueError:
                    return None
        return None

    def sample(self) -> dict[str, Any]:
        """The fields of ONBOARD_COMPUTER_STATUS (unused ones set as the message defines)."""
        cpu = [min(max(c, 0), 100) for c in self.cpu_load_pct()[:CPU_SLOTS]]
        board, cores = self.temperatures_c()
        mem, storage, gpu = self.memory_mib(), self.storage_mib(), self.gpu_load_pct()
        clamp8: Callable[[int], int] = lambda c: max(-128, min(126, c))  # noqa: E731  (127 means unused)
        return {
            "time_usec": int(time.time() * 1e6),
            "uptime": int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF,
            "type": 0,  # mission computer, primary
            "cpu_cores": cpu + [U8_UNUSED] * (CPU_SLOTS - len(cpu)),
            "cpu_combined": [U8_UNUSED] * 10,
            "gpu_cores": [gpu if gpu is not None else U8_UNUSED] + [U8_UNUSED] * 3,
            "gpu_combined": [U8_UNUSED] * 10,
            "temperature_board": clamp8(board) if board is not None else I8_UNUSED,
            "temperature_core": [clamp8(c) for c in cores] + [I8_UNUSED] * (TEMP_SLOTS - len(cores)),
            "fan_speed": [I16_UNUSED] * 4,
            "ram_usage": mem[0] if mem else U32_UNUSED,
            "ram_total": mem[1] if mem else U32_UNUSED,
            "storage_type": [U32_UNUSED] * 4,
            "storage_usage": [storage[0] if storage else U32_UNUSED] + [U32_UNUSED] * 3,
            "storage_total": [storage[1] if storage else U32_UNUSED] + [U32_UNUSED] * 3,
            "link_type": [U32_UNUSED] * 6,
            "link_tx_rate": [U32_UNUSED] * 6,
            "link_rx_rate": [U32_UNUSED] * 6,
            "link_tx_max": [U32_UNUSED] * 6,
            "link_rx_max": [U32_UNUSED] * 6,
        }


def summary_line(fields: dict[str, Any]) -> str:
    """'cpu 34 % (2 cores), 52 C, mem 1.2/7.6 GiB' from sample()'s fields, for a display."""
    cpu = [c for c in fields["cpu_cores"] if c != U8_UNUSED]
    parts = [f"cpu {sum(cpu) / len(cpu):.0f} % ({len(cpu)} cores)" if cpu else "cpu ?"]
    temps = [t for t in fields["temperature_core"] if t != I8_UNUSED]
    board = fields["temperature_board"]
    if temps or board != I8_UNUSED:
        parts.append(f"{max(temps) if temps else board} C")
    if fields["ram_total"] != U32_UNUSED:
        parts.append(f"mem {fields['ram_usage'] / 1024:.1f}/{fields['ram_total'] / 1024:.1f} GiB")
    return ", ".join(parts)
