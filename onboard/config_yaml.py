"""Reading config files: safe YAML and a section reader whose errors name file and field.

A bad value raises `ConfigError` (a `UserError`) with one line, e.g.
``mission.yaml: budget: must be a positive integer, got -3``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import yaml

from onboard.errors import UserError


class ConfigError(UserError):
    """A config file is malformed: one line naming the file and the field."""


class _Section:
    """Reads one mapping from a config file and reports errors as `file: dotted.key: reason`."""

    def __init__(self, data: Any, where: str, prefix: str = "") -> None:
        self.where, self.prefix = where, prefix
        if data is None:
            data = {}
        if not isinstance(data, dict):
            key = prefix.rstrip(".") or "(top level)"
            raise ConfigError(f"{where}: {key}: must be a mapping, got {type(data).__name__}")
        self.data = data
        self.used: set[str] = set()

    def error(self, key: str, reason: str) -> ConfigError:
        return ConfigError(f"{self.where}: {self.prefix}{key}: {reason}")

    def _get(self, key: str, default: Any, required: bool) -> Any:
        self.used.add(key)
        if key not in self.data or self.data[key] is None:
            if required:
                raise self.error(key, "is required")
            return default
        return self.data[key]

    def sub(self, key: str) -> _Section:
        return _Section(self._get(key, {}, False), self.where, f"{self.prefix}{key}.")

    def has(self, key: str) -> bool:
        return self.data.get(key) is not None

    def num(self, key: str, default: float | None = None, *, lo: float | None = None, hi: float | None = None,
            lo_open: bool = False, required: bool = False) -> float | None:  # fmt: skip
        v = self._get(key, default, required)
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.error(key, f"must be a finite number, got {v!r}")
        if lo is not None and (v <= lo if lo_open else v < lo):
            raise self.error(key, f"must be {'>' if lo_open else '>='} {lo}, got {v!r}")
        if hi is not None and v > hi:
            raise self.error(key, f"must be <= {hi}, got {v!r}")
        return float(v)

    def pos_int(self, key: str, default: int | None = None, required: bool = False) -> int | None:
        v = self._get(key, default, required)
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise self.error(key, f"must be a positive integer, got {v!r}")
        return v

    def boolean(self, key: str, default: bool) -> bool:
        v = self._get(key, default, False)
        if not isinstance(v, bool):
            raise self.error(key, f"must be true or false, got {v!r}")
        return v

    def text(self, key: str, default: str | None = None, *, choices: tuple[str, ...] | None = None,
             required: bool = False) -> str | None:  # fmt: skip
        v = self._get(key, default, required)
        if v is None:
            return None
        if not isinstance(v, str) or not v:
            raise self.error(key, f"must be a non-empty string, got {v!r}")
        if choices is not None and v not in choices:
            raise self.error(key, f"must be one of {', '.join(choices)}, got {v!r}")
        return v

    def path(self, key: str, base: Path, *, must_exist: bool = True, required: bool = False) -> Path | None:
        v = self.text(key, required=required)
        if v is None:
            return None
        p = Path(v).expanduser()
        p = p if p.is_absolute() else (base / p)
        if must_exist and not p.exists():
            raise self.error(key, f"file not found: {p}")
        return p.resolve() if must_exist else p

    def check_unknown(self) -> None:
        extra = sorted(set(map(str, self.data)) - self.used)
        if extra:
            raise self.error(extra[0], "unknown key (check the spelling)")


def _read_yaml(path: Path) -> Any:
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "invalid YAML"
        raise ConfigError(f"{path.name}: invalid YAML{at}: {problem}") from None
