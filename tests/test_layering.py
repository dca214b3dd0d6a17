"""The flashed runtime does not depend on benchmark or host tooling (issue 14 item 3).

Every import statement - top level or inside a function - under the runtime packages is read
from the source; none may name onboard.bench, onboard.tools or the top-level export package.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RUNTIME_PACKAGES = ("core", "runtime", "vehicle", "perception", "vision", "planners", "sim")
FORBIDDEN = ("onboard.bench", "onboard.tools", "export")


def imported_modules(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module))
    return found


def _forbidden(module: str) -> bool:
    return any(module == f or module.startswith(f + ".") for f in FORBIDDEN)


@pytest.mark.parametrize("package", RUNTIME_PACKAGES)
def test_runtime_packages_import_no_bench_tools_or_export(package: str) -> None:
    files = sorted((ROOT / "onboard" / package).rglob("*.py"))
    assert files, f"onboard/{package} has no modules"
    bad = [
        f"{p.relative_to(ROOT)}:{line} imports {mod}"
        for p in files
        for line, mod in imported_modules(p)
        if _forbidden(mod)
    ]
    assert not bad, "\n".join(bad)


def test_the_check_sees_lazy_imports(tmp_path: Path) -> None:
    src = tmp_path / "m.py"
    src.write_text("def f():\n    from onboard.bench.suites import run_one\n    import export.cli\n")
    assert [m for _, m in imported_modules(src) if _forbidden(m)] == ["onboard.bench.suites", "export.cli"]
