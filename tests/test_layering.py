"""The package layering of docs/architecture.md holds, read off the source's imports.

Every ``import``/``from ... import`` of every module is read with :mod:`ast` (also the ones
inside functions, which a runtime import graph would miss) and checked against the allowed
direction of dependencies; the module graph has no cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("hal", "wbc", "safety", "suf", "deploy", "tools")

ALLOWED: dict[str, tuple[str, ...]] = {
    "hal": ("hal",),
    "suf": ("suf", "hal.description", "hal.errors", "hal.exit_codes", "hal.help_format"),
    "wbc": ("wbc", "hal"),
    "safety": ("safety", "hal", "suf"),
    "deploy": ("deploy", "hal", "wbc", "safety", "suf"),
    "tools": PACKAGES,
}
"""What each package may import (a prefix of the imported module's dotted name).

``hal.description`` (the one robot description) may be used by every package, and with it the
small shared modules of the command lines (``hal.errors``, ``hal.exit_codes``,
``hal.help_format``); ``tools`` may use everything and nothing imports ``tools``.
"""


def _module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    out: dict[str, Path] = {}
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            out[_module_name(path)] = path
    return out


def _imports(name: str, path: Path) -> list[tuple[str, int]]:
    """(imported module, line) of every import in the file, relative ones resolved."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    out: list[tuple[str, int]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".")
                base = base[: len(base) - node.level + (1 if is_pkg else 0)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.append((mod, node.lineno))
            # ``from pkg import module`` imports the module too
            out += [(f"{mod}.{a.name}", node.lineno) for a in node.names]
    return out


def _project(mod: str, modules: dict[str, Path]) -> str | None:
    """The project module ``mod`` names (itself or its longest known prefix), or None."""
    parts = mod.split(".")
    if parts[0] not in PACKAGES:
        return None
    while parts:
        cand = ".".join(parts)
        if cand in modules:
            return cand
        parts.pop()
    return None


MODULES = _modules()


def test_the_scan_sees_the_packages() -> None:
    for pkg in PACKAGES:
        assert any(m.split(".")[0] == pkg for m in MODULES), pkg
    assert len(MODULES) > 100


def _violations(name: str, path: Path) -> list[str]:
    """The imports of module ``name`` that its package may not make."""
    allowed = ALLOWED[name.split(".")[0]]
    out = []
    for mod, line in _imports(name, path):
        if mod.split(".")[0] not in PACKAGES:
            continue
        if not any(mod == a or mod.startswith(a + ".") for a in allowed):
            out.append(f"{path}:{line} imports {mod}")
    return out


@pytest.mark.parametrize("pkg", [p for p in PACKAGES if p != "tools"])
def test_package_imports_follow_the_layering(pkg: str) -> None:
    bad: list[str] = []
    for name, path in MODULES.items():
        if name.split(".")[0] == pkg:
            bad += _violations(name, path)
    assert not bad, "layering broken:\n" + "\n".join(sorted(set(bad)))


def test_no_import_cycle_between_modules() -> None:
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for name, path in MODULES.items():
        for mod, _line in _imports(name, path):
            target = _project(mod, MODULES)
            if target is not None and target != name and not name.startswith(target + "."):
                # a package's __init__ is not a dependency of its own submodules
                graph[name].add(target)
    cycles = _strongly_connected(graph)
    assert not cycles, "import cycles:\n" + "\n".join(" <-> ".join(sorted(c)) for c in cycles)


def _strongly_connected(graph: dict[str, set[str]]) -> list[set[str]]:
    """Tarjan's algorithm, iterative: the components with more than one module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[set[str]] = []
    counter = 0
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, it = work[-1]
            advanced = False
            for nxt in it:
                if nxt not in index:
                    index[nxt] = low[nxt] = counter
                    counter += 1
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(sorted(graph[nxt]))))
                    advanced = True
                    break
                if nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
            if advanced:
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                comp = set()
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.add(w)
                    if w == node:
                        break
                if len(comp) > 1:
                    out.append(comp)
    return out


def test_the_checker_catches_a_forbidden_import(tmp_path: Path) -> None:
    """A hal module importing wbc inside a function, or a wbc module importing tools."""
    f = tmp_path / "bad.py"
    f.write_text("import numpy\n\ndef f():\n    from wbc.model import build_model\n"
                 "    return build_model\n")
    assert any("imports wbc.model" in v for v in _violations("hal.bad", f))
    assert _violations("deploy.bad", f) == []
    g = tmp_path / "worse.py"
    g.write_text("from tools import bench_common\n")
    assert any("imports tools" in v for v in _violations("wbc.worse", g))
