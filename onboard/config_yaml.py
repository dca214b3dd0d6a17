"""Reading config files: safe YAML, a section reader whose errors name file and field, and a
reader that fills a config dataclass from its fields.

A bad value raises `ConfigError` (a `UserError`) with one line, e.g.
``mission.yaml: budget: must be a positive integer, got -3``.

Each default and each bound is written once, on the dataclass field::

    altitude_m: float = field(default=60.0, metadata=rule(gt=0))

and `read_dataclass` reads the section by the field's type (bool, int, float, str, Path, a nested
config dataclass, each optionally `| None`), default and `rule`.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TypeVar, overload

import yaml

from onboard.errors import UserError

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T", bound="DataclassInstance")


class ConfigError(UserError):
    """A config file is malformed: one line naming the file and the field."""


@dataclass(frozen=True)
class Rule:
    """What a field's value may be: bounds (numbers), choices (strings), and a last check.

    `what` names an integer field's kind in its error ("a port number 1..65535"); by default it
    follows from the bounds ("a positive integer"). `check` returns an error reason or None.
    """

    gt: float | None = None
    ge: float | None = None
    le: float | None = None
    choices: tuple[str, ...] | None = None
    what: str | None = None
    check: Callable[[Any], str | None] | None = None

    def int_lo(self) -> int | None:
        """The smallest integer the bounds allow."""
        if self.gt is not None:
            return math.floor(self.gt) + 1
        return None if self.ge is None else math.ceil(self.ge)

    def int_kind(self) -> str:
        if self.what is not None:
            return self.what
        lo, hi = self.int_lo(), self.le
        if hi is None and lo == 1:
            return "a positive integer"
        if hi is None and lo == 0:
            return "a non-negative integer"
        if lo is None and hi is None:
            return "an integer"
        return f"an integer in {_fmt(lo)}..{_fmt(hi)}"


def _fmt(x: float | None) -> str:
    return "" if x is None else f"{x:g}"


RULE_KEY = "config_rule"
NO_RULE = Rule()
REQUIRED: Any = object()  # read_dataclass: a field without a default must be given


def rule(
    *,
    gt: float | None = None,
    ge: float | None = None,
    le: float | None = None,
    choices: tuple[str, ...] | None = None,
    what: str | None = None,
    check: Callable[[Any], str | None] | None = None,
) -> Mapping[str, Rule]:
    """Field metadata: `field(default=..., metadata=rule(gt=0, le=30))`. Bounds are stored as
    floats, so an error names them as such (``must be > 0.0, got 0``)."""
    if gt is not None and ge is not None:
        raise ValueError("give gt or ge, not both")
    r = Rule(
        gt=_float_or_none(gt),
        ge=_float_or_none(ge),
        le=_float_or_none(le),
        choices=choices,
        what=what,
        check=check,
    )
    return {RULE_KEY: r}


def _float_or_none(x: float | None) -> float | None:
    return None if x is None else float(x)


def field_rule(f: dataclasses.Field[Any]) -> Rule:
    r = f.metadata.get(RULE_KEY, NO_RULE)
    assert isinstance(r, Rule)
    return r


class _Section:
    """Reads one mapping from a config file and reports errors as `file: dotted.key: reason`."""

    def __init__(self, data: Any, where: str, prefix: str = "") -> None:
        self.where, self.prefix = where, prefix
        if data is None:
            data = {}
        if not isinstance(data, dict):
            key = prefix.rstrip(".") or "(top level)"
            raise ConfigError(f"{where}: {key}: must be a mapping, got {type(data).__name__}")
        self.data: dict[Any, Any] = data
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

    # -- numbers -------------------------------------------------------------------------------
    def _float(self, key: str, v: Any, r: Rule) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.error(key, f"must be a finite number, got {v!r}")
        if r.gt is not None and v <= r.gt:
            raise self.error(key, f"must be > {r.gt}, got {v!r}")
        if r.ge is not None and v < r.ge:
            raise self.error(key, f"must be >= {r.ge}, got {v!r}")
        if r.le is not None and v > r.le:
            raise self.error(key, f"must be <= {r.le}, got {v!r}")
        return float(v)

    @overload
    def num(
        self,
        key: str,
        default: float,
        *,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
        required: bool = False,
    ) -> float: ...
    @overload
    def num(
        self,
        key: str,
        default: None = None,
        *,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
        required: Literal[True],
    ) -> float: ...
    @overload
    def num(
        self,
        key: str,
        default: None = None,
        *,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
        required: bool = False,
    ) -> float | None: ...
    def num(
        self,
        key: str,
        default: float | None = None,
        *,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
        required: bool = False,
    ) -> float | None:
        """A finite number, > lo (lo_open) or >= lo, and <= hi."""
        v = self._get(key, default, required)
        if v is None:
            return None
        r = Rule(gt=lo if lo_open else None, ge=None if lo_open else lo, le=hi)
        return self._float(key, v, r)

    def _int(self, key: str, v: Any, r: Rule) -> int:
        lo = r.int_lo()
        if (
            isinstance(v, bool)
            or not isinstance(v, int)
            or (lo is not None and v < lo)
            or (r.le is not None and v > r.le)
        ):
            raise self.error(key, f"must be {r.int_kind()}, got {v!r}")
        return int(v)

    @overload
    def pos_int(self, key: str, default: int, required: bool = False) -> int: ...
    @overload
    def pos_int(self, key: str, default: None = None, *, required: Literal[True]) -> int: ...
    @overload
    def pos_int(self, key: str, default: None = None, required: bool = False) -> int | None: ...
    def pos_int(self, key: str, default: int | None = None, required: bool = False) -> int | None:
        v = self._get(key, default, required)
        return None if v is None else self._int(key, v, Rule(ge=1.0))

    # -- flags and text ------------------------------------------------------------------------
    def boolean(self, key: str, default: bool) -> bool:
        v = self._get(key, default, False)
        if not isinstance(v, bool):
            raise self.error(key, f"must be true or false, got {v!r}")
        return v

    def _text(self, key: str, v: Any, r: Rule) -> str:
        if not isinstance(v, str) or not v:
            raise self.error(key, f"must be a non-empty string, got {v!r}")
        if r.choices is not None and v not in r.choices:
            raise self.error(key, f"must be one of {', '.join(r.choices)}, got {v!r}")
        return v

    @overload
    def text(
        self, key: str, default: str, *, choices: tuple[str, ...] | None = None, required: bool = False
    ) -> str: ...
    @overload
    def text(
        self,
        key: str,
        default: None = None,
        *,
        choices: tuple[str, ...] | None = None,
        required: Literal[True],
    ) -> str: ...
    @overload
    def text(
        self,
        key: str,
        default: None = None,
        *,
        choices: tuple[str, ...] | None = None,
        required: bool = False,
    ) -> str | None: ...
    def text(
        self,
        key: str,
        default: str | None = None,
        *,
        choices: tuple[str, ...] | None = None,
        required: bool = False,
    ) -> str | None:
        v = self._get(key, default, required)
        return None if v is None else self._text(key, v, Rule(choices=choices))

    @overload
    def path(self, key: str, base: Path, *, must_exist: bool = True, required: Literal[True]) -> Path: ...
    @overload
    def path(
        self, key: str, base: Path, *, must_exist: bool = True, required: bool = False
    ) -> Path | None: ...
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

    # -- a whole dataclass ---------------------------------------------------------------------
    def value(self, key: str, kind: Any, default: Any, r: Rule, base: Path) -> Any:
        """The value of `key` as type `kind` (a resolved annotation), checked against `r`; `default`
        when absent (`REQUIRED`: the key must be given)."""
        optional, kind = _unwrap_optional(kind)
        if dataclasses.is_dataclass(kind) and isinstance(kind, type):
            if optional and not self.has(key):
                self.used.add(key)
                return None
            return read_dataclass(kind, self.sub(key), base)
        if kind is Path:
            p = self.path(key, base, required=default is REQUIRED)
            return default if p is None else p
        v = self._get(key, default, required=default is REQUIRED)
        if v is None:
            return None
        if kind is bool:
            if not isinstance(v, bool):
                raise self.error(key, f"must be true or false, got {v!r}")
            out: Any = v
        elif kind is int:
            out = self._int(key, v, r)
        elif kind is float:
            out = self._float(key, v, r)
        elif kind is str:
            out = self._text(key, v, r)
        else:
            raise TypeError(f"read_dataclass: no reader for {self.prefix}{key} of type {kind!r}")
        if r.check is not None and (reason := r.check(out)) is not None:
            raise self.error(key, reason)
        return out


def _unwrap_optional(kind: Any) -> tuple[bool, Any]:
    """(True, X) for `X | None`, (False, X) for X."""
    if isinstance(kind, types.UnionType) or typing.get_origin(kind) is typing.Union:
        args = [a for a in typing.get_args(kind) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(kind)) == 2:
            return True, args[0]
    return False, kind


def read_dataclass(cls: type[T], s: _Section, base: Path, **given: Any) -> T:
    """`cls(**given, ...)` with every other field read from section `s` by its type, default and
    `rule` metadata, in field order; then refuses keys the section does not know.

    Fields that need more than a type and a rule (cross-field checks, files) are read by the
    caller and passed in `given`; keys those readers consume are marked used by `_Section`.
    """
    hints = typing.get_type_hints(cls)
    values = dict(given)
    for f in dataclasses.fields(cls):
        if f.name in values or not f.init:
            continue
        default = REQUIRED if f.default is dataclasses.MISSING else f.default
        values[f.name] = s.value(f.name, hints[f.name], default, field_rule(f), base)
    s.check_unknown()
    return cls(**values)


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
