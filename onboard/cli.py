"""`searchtta` command line: one sub-command per module, registered below.

Each command module exposes `register(subparsers)` (or the function named after its ':' in
COMMANDS), which adds its parser and sets
`func=callable(args) -> int`. Errors meant for the user raise `UserError`: printed as one
line, exit code 2, no traceback. A command whose module fails to import (a missing optional
dependency, a broken install) stays listed: `--help` shows why, and running it prints that one
line and exits 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from onboard.errors import UserError

DISTRIBUTION = "search-tta-onboard"
# ("module[:register function]", sub-command) - imported lazily so `searchtta --help` stays fast.
COMMANDS: list[tuple[str, str]] = [
    ("onboard.runtime.cli", "run"),
    ("onboard.bench.cli", "bench"),
    ("export.cli", "export"),
    ("onboard.tools.profile_cli", "profile"),
    ("onboard.vehicle.sitl_lite.cli", "sitl-lite"),
    ("export.hub_cli:register_models", "models"),
    ("export.hub_cli:register_data", "data"),
]


def version() -> str:
    """The installed distribution's version (from its metadata; `pip install -e .` records it)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version(DISTRIBUTION)
    except PackageNotFoundError:
        return "unknown (not installed; pip install -e .)"


def build_parser(
    only: str | None = None, unavailable: dict[str, str] | None = None
) -> argparse.ArgumentParser:
    """The parser; `unavailable` (if given) receives command -> why for commands whose import failed."""
    parser = argparse.ArgumentParser(
        prog="searchtta",
        description=(
            "Onboard runtime for autonomous visual search (Search-TTA). "
            "Run `searchtta COMMAND --help` for each command."
        ),
    )
    parser.add_argument("--version", action="version", version=f"searchtta {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for entry, name in COMMANDS:
        if only is not None and name != only:
            sub.add_parser(name, help=f"(see `searchtta {name} --help`)", add_help=False)
            continue
        module_name, _, function = entry.partition(":")
        try:
            module = importlib.import_module(module_name)
        except Exception as exc:  # ImportError, or the module raised while importing
            why = _first_line(f"{type(exc).__name__}: {exc}")
            sub.add_parser(name, help=f"(unavailable: {why})", add_help=False)
            if unavailable is not None:
                unavailable[name] = why
            continue
        getattr(module, function or "register")(sub)
    return parser


def _first_line(text: str) -> str:
    return (text.strip().splitlines() or ["import failed"])[0]


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    first = next((a for a in argv if not a.startswith("-")), None)
    unavailable: dict[str, str] = {}
    parser = build_parser(only=first if first in {n for _, n in COMMANDS} else None, unavailable=unavailable)
    if first in unavailable:  # before parsing: its own arguments are unknown
        print(f"searchtta {first}: unavailable: {unavailable[first]}", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0 if not argv else 2
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"searchtta {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"searchtta {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
