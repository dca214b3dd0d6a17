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


# ----- no import cycles (issue 14 item 2) ---------------------------------------------------------
CYCLE_ROOTS = ("onboard", "export")


def module_files(root: Path, packages: tuple[str, ...] = CYCLE_ROOTS) -> dict[str, Path]:
    """Dotted name -> file for every module under `packages` (a package's __init__ is the package)."""
    out: dict[str, Path] = {}
    for pkg in packages:
        for p in sorted((root / pkg).rglob("*.py")):
            parts = list(p.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = p
    return out


def import_edges(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The modules `name` imports (every statement, lazy ones too; relative imports resolved).
    `from pkg import x` counts as importing pkg.x where that is a module. Packages (their
    __init__) are left out: importing a.b.c runs a/__init__ and a/b/__init__, which is not the cycle
    this looks for. Imports under `if TYPE_CHECKING:` never run and are left out too."""
    is_pkg = path.name == "__init__.py"
    tree = ast.parse(path.read_text(), filename=str(path))
    typing_only = {
        id(inner)
        for node in ast.walk(tree)
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)
        for stmt in node.body
        for inner in ast.walk(stmt)
    }
    targets: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            targets |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = name.split(".")
                anchor = anchor if is_pkg else anchor[:-1]
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join([*anchor, base] if base else anchor)
            targets.add(base)
            targets |= {f"{base}.{alias.name}" for alias in node.names}
    packages = {n for n, p in modules.items() if p.name == "__init__.py"}
    return {t for t in targets if t in modules and t not in packages and t != name}


def import_cycles(root: Path, packages: tuple[str, ...] = CYCLE_ROOTS) -> list[list[str]]:
    """Strongly connected components of more than one module in the import graph (Tarjan)."""
    modules = module_files(root, packages)
    graph = {n: sorted(import_edges(n, p, modules)) for n, p in modules.items() if p.name != "__init__.py"}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, []):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return cycles


def test_no_import_cycle_among_onboard_and_export_modules() -> None:
    cycles = import_cycles(ROOT)
    assert not cycles, "import cycles:\n" + "\n".join(" <-> ".join(c) for c in cycles)


def test_the_cycle_check_sees_lazy_and_relative_imports(tmp_path: Path) -> None:
    pkg = tmp_path / "onboard" / "runtime"
    pkg.mkdir(parents=True)
    for init in (tmp_path / "onboard" / "__init__.py", pkg / "__init__.py"):
        init.write_text("from onboard.runtime import a\n")  # a package's own __init__: not a cycle
    (pkg / "a.py").write_text("from onboard.runtime.b import f\n")
    (pkg / "b.py").write_text("def f():\n    from . import c\n")
    (pkg / "c.py").write_text("def g():\n    import onboard.runtime.a\n")
    (pkg / "d.py").write_text("from onboard.runtime import a\n")  # into the cycle, not part of it
    assert import_cycles(tmp_path, ("onboard",)) == [
        ["onboard.runtime.a", "onboard.runtime.b", "onboard.runtime.c"]
    ]
    (pkg / "c.py").write_text("def g():\n    import json\n")  # the cycle broken
    assert import_cycles(tmp_path, ("onboard",)) == []
