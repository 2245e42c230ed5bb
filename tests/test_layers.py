"""The import arrows of ``docs/design.md`` hold, and no module imports itself in a circle.

Read from the source with ``ast`` (nothing is imported), counting imports inside
functions too: a deferred import is still an arrow. Imports under ``if TYPE_CHECKING:``
count as well: a module that needs another's types to be read depends on it, and a
circle hidden behind ``TYPE_CHECKING`` is still a circle for whoever reads the code.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Mapping
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("movemaster", "vision", "sim_twin", "kb", "tools")

#: What each package may import of the others (whole packages, or single modules).
ALLOWED: dict[str, tuple[str, ...]] = {
    "movemaster": (),
    "vision": ("movemaster.tomlconf",),
    "kb": ("movemaster", "vision.errors", "vision.observation"),
    "sim_twin": ("movemaster", "vision"),
    "tools": ("movemaster", "vision", "sim_twin", "kb"),
}


def _module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path, root: Path = ROOT, modules: Iterable[str] | None = None) -> set[str]:
    """Absolute names of the project modules ``path`` (under ``root``) imports, type-only
    imports included."""
    known = set(MODULES if modules is None else modules)
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    me = _module_name(path, root)
    pkg = me if path.name == "__init__.py" else me.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            for a in node.names:  # "from pkg import module" names the module, else pkg itself
                out.add(f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod)
    return {m for m in out if m.split(".")[0] in PACKAGES}


def _modules(root: Path = ROOT) -> dict[str, Path]:
    return {_module_name(p, root): p for pkg in PACKAGES for p in (root / pkg).rglob("*.py")}


MODULES = _modules()


def _resolve(name: str, modules: Mapping[str, Path]) -> str | None:
    """The module a dotted import name refers to (a name imported from a module maps to it)."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def _graph(root: Path = ROOT) -> dict[str, set[str]]:
    modules = MODULES if root == ROOT else _modules(root)
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        deps = {_resolve(m, modules) for m in _imports(path, root, modules)}
        graph[name] = {d for d in deps if d and d != name}
    return graph


def _circles(graph: Mapping[str, set[str]]) -> list[list[str]]:
    """Every circle a depth-first walk of ``graph`` finds (each as its modules, first again at the end)."""
    cycles: list[list[str]] = []
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> None:
        state[n] = 1
        stack.append(n)
        for d in sorted(graph[n]):
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d)
        stack.pop()
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n)
    return cycles


@pytest.mark.parametrize("package", PACKAGES)
def test_import_arrows_point_one_way(package: str) -> None:
    bad = []
    for name, path in MODULES.items():
        if name.split(".")[0] != package:
            continue
        for imp in sorted(_imports(path)):
            top = imp.split(".")[0]
            if top == package:
                continue
            if not any(imp == a or imp.startswith(a + ".") for a in ALLOWED[package]):
                bad.append(f"{name} imports {imp}")
    assert not bad, "import arrows broken (see docs/design.md):\n" + "\n".join(bad)


def test_no_module_imports_itself_in_a_circle() -> None:
    cycles = _circles(_graph())
    assert not cycles, "import circles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_a_circle_behind_type_checking_is_found(tmp_path: Path) -> None:
    """The checker itself: a circle one side of which imports for annotations only."""
    pkg = tmp_path / "kb"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from .b import B\n\nclass A: ...\n")
    (pkg / "b.py").write_text("from typing import TYPE_CHECKING\n\nif TYPE_CHECKING:\n    from .a import A\n\nclass B: ...\n")
    (pkg / "c.py").write_text("from kb.a import A\n")
    cycles = _circles(_graph(tmp_path))
    assert cycles == [["kb.a", "kb.b", "kb.a"]]
