"""Bench journal: an interrupted `searchtta bench --json F.json` resumes where it stopped.

Every finished episode is appended to a journal beside F.json as one JSON line (flushed; a torn
last line from a kill is ignored), so hours of episodes - the rl rows cost 6-9 s an episode on
a 2-core CPU - survive Ctrl-C, a reboot or a session's end. `--resume` loads the finished
episodes and flies only the others; the figures are those of an uninterrupted run (an episode
depends only on its index and the options, never on which run flew it). The journal is named
after the arm's options (F.<key>.journal.jsonl: the run and its `--baseline` arm keep separate
journals) and removed once F.json and its CSVs are written.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from onboard.core.metrics import EpisodeMetrics
from onboard.errors import UserError

FORMAT = 1


def options_key(options: Mapping[str, Any]) -> str:
    """A short stable key of an arm's options (what decides its episodes' figures)."""
    text = json.dumps(options, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


class Journal:
    """Append-only record of one arm's finished episodes (index -> EpisodeMetrics)."""

    def __init__(self, json_path: Path, options: Mapping[str, Any]) -> None:
        self.options = {k: options[k] for k in sorted(options)}
        key = options_key(self.options)
        self.path = json_path.with_name(f"{json_path.stem}.{key}.journal.jsonl")
        self._file: Any = None

    def exists(self) -> bool:
        return self.path.exists()

    def load(self) -> dict[int, EpisodeMetrics]:
        """The finished episodes recorded so far ({} without a journal)."""
        if not self.path.exists():
            return {}
        names = {f.name for f in dataclasses.fields(EpisodeMetrics)}
        done: dict[int, EpisodeMetrics] = {}
        with self.path.open() as f:
            lines = f.read().splitlines()
        for n, line in enumerate(lines):
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                if n == len(lines) - 1:
                    break  # the line a kill cut short: that episode is flown again
                raise UserError(
                    f"{self.path}:{n + 1}: not a journal line; delete the file to start over"
                ) from None
            if n == 0:
                if rec.get("format") != FORMAT or rec.get("options") != json.loads(
                    json.dumps(self.options, default=str)
                ):
                    raise UserError(f"{self.path} was written for other options; delete it to start over")
                continue
            if set(rec.get("metrics", {})) != names:
                raise UserError(f"{self.path}:{n + 1}: episode record without the bench's figures")
            done[int(rec["index"])] = EpisodeMetrics(**rec["metrics"])
        return done

    def open(self, fresh: bool) -> None:
        """Start appending (fresh: a new journal, replacing any old one)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        new = fresh or not self.path.exists()
        if not new:
            self._drop_torn_tail()
        self._file = self.path.open("w" if new else "a")
        if new:
            self._write({"format": FORMAT, "options": self.options})

    def _drop_torn_tail(self) -> None:
        """Cut a last line a kill left without its newline, so the next record starts a line of
        its own (appended to the torn line, it would make a broken line inside the journal)."""
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):
            with self.path.open("r+b") as f:
                f.truncate(data.rfind(b"\n") + 1)

    def record(self, index: int, metrics: EpisodeMetrics) -> None:
        self._write({"index": int(index), "metrics": dataclasses.asdict(metrics)})

    def _write(self, rec: dict[str, Any]) -> None:
        self._file.write(json.dumps(rec, default=str) + "\n")
        self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def remove(self) -> None:
        self.close()
        self.path.unlink(missing_ok=True)


class JournaledResults(dict[int, EpisodeMetrics]):
    """The bench's results dict: every episode set into it is also appended to the journal."""

    def __init__(self, journal: Journal, done: Mapping[int, EpisodeMetrics]) -> None:
        super().__init__(done)
        self.journal = journal

    def __setitem__(self, index: int, metrics: EpisodeMetrics) -> None:
        super().__setitem__(index, metrics)
        self.journal.record(index, metrics)
