"""Recording: the JSON-lines event log and the per-step checkpoint used by --resume.

The event log is appended and flushed line by line, so a killed mission keeps every event up
to the kill. The checkpoint is rewritten after every step atomically (temp file + os.replace):
it always holds a complete, consistent state, never a half-written one.
"""

from __future__ import annotations

import enum
import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from onboard.clock import Clock

CHECKPOINT_VERSION = 1


def _jsonable(v: Any) -> Any:
    if isinstance(v, enum.Enum):  # a Reason: its plain name, for the file and for every sink
        return v.value
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, tuple):
        return list(v)
    return v


class EventLog:
    """Every record the mission publishes: appended to events.jsonl, then handed to each sink
    (`subscribe(fn)`: a ground-station link, a live map, ...). A sink that raises is dropped from
    the flight with one logged line; the file record is already written."""

    def __init__(self, path: Path, clock: Clock) -> None:
        self.path, self.clock = Path(path), clock
        self.path.parent.mkdir(parents=True, exist_ok=True)
        torn = (
            self.path.exists() and self.path.stat().st_size > 0 and not self.path.read_bytes().endswith(b"\n")
        )
        self._fh = self.path.open("a", encoding="utf-8")
        if torn:  # a killed run may have left half a line: keep it on its own line, start clean
            self._fh.write("\n")
        self._sinks: list[Callable[[dict[str, Any]], None]] = []

    def subscribe(self, sink: Callable[[dict[str, Any]], None]) -> None:
        """Call `sink(record)` for every record from now on (on the mission loop: keep it quick)."""
        self._sinks.append(sink)

    def __call__(self, event: str, **fields: Any) -> None:
        rec = {"event": event, "wall": round(time.time(), 4), "t": round(self.clock.now(), 3)}
        rec.update({k: _jsonable(v) for k, v in fields.items()})
        self._fh.write(json.dumps(rec, default=_jsonable) + "\n")
        self._fh.flush()
        for sink in list(self._sinks):
            try:
                sink(rec)
            except Exception as exc:  # a display must never take the flight down
                self._sinks.remove(sink)
                self(
                    "sink_failed",
                    sink=getattr(sink, "__qualname__", repr(sink)),
                    error=f"{type(exc).__name__}: {exc}",
                )

    def close(self) -> None:
        self._fh.close()


def read_events(path: Path) -> list[dict[str, Any]]:
    """The records of an event log; a line torn by a kill (the process died mid-write) is skipped."""
    out: list[dict[str, Any]] = []
    p = Path(path)
    if not p.exists():
        return out
    for line in p.read_text(encoding="utf-8").splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if isinstance(rec, dict):
            out.append(rec)
    return out


def write_json_atomic(path: Path, data: Any, fsync: bool = True) -> None:
    """Replace `path` with `data` atomically (temp file + os.replace): readers and a killed process
    only ever see the old or the new complete file. `fsync=False` leaves flushing to disk to the
    caller (see `fsync_file`): a loaded disk can take 100+ ms to fsync, too long for the loop."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", encoding="utf-8") as fh:
        json.dump(data, fh, default=_jsonable)
        if fsync:
            fh.flush()
            os.fsync(fh.fileno())
    os.replace(tmp, path)


def fsync_file(path: Path) -> None:
    """Flush a file and its directory entry to disk (run off the event loop)."""
    try:
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        dfd = os.open(Path(path).parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass  # replaced again meanwhile, or a filesystem without directory fsync: the next one covers it


def read_checkpoint(out_dir: Path) -> dict[str, Any] | None:
    from onboard.runtime.run_dir import RunDir

    p = RunDir(out_dir).checkpoint
    if not p.exists():
        return None
    try:
        data: dict[str, Any] = json.loads(p.read_text())
    except ValueError as exc:
        from onboard.errors import UserError

        raise UserError(f"{p}: checkpoint unreadable ({exc}); cannot resume") from None
    if data.get("version") != CHECKPOINT_VERSION:
        from onboard.errors import UserError

        raise UserError(f"{p}: checkpoint version {data.get('version')!r} not supported")
    return dict(data)
