"""The packages' import structure, derived from the source: layers point one way, no cycles, short modules.

Every import counts, those inside functions too (a lazy import is still a dependency), except those under
``if TYPE_CHECKING:``. The layers of fgraph, lowest first, are listed in :data:`LAYERS`; a module may
import its own layer or lower ones, never a higher one, and no group of modules may import each other in a
cycle. ``kalman`` and ``i2c`` sit above fgraph and use its public names only.
"""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx
import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("fgraph", "kalman", "i2c")
MAX_LINES = 600

#: fgraph's layers, lowest first: a module's layer is that of the longest prefix listed
LAYERS = (
    ("fgraph.exceptions", "fgraph.linalg", "fgraph.validate", "fgraph.jacobians", "fgraph.bulk"),
    ("fgraph.messages",),
    ("fgraph.scan",),
    ("fgraph.model",),
    ("fgraph.rules",),
    ("fgraph.inference",),
    ("fgraph.chain",),
    ("fgraph.api",),
    ("fgraph.frontend",),
    ("fgraph.view",),
    ("fgraph", "fgraph.__main__"),
    ("kalman",),
    ("i2c",),
)


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict:
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _imports(path: Path, module: str):
    """``(target module, imported name or None)`` of every import in a file."""
    tree = ast.parse(path.read_text())
    skipped = {id(sub) for node in ast.walk(tree)
               if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)
               for sub in ast.walk(node)}
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, None
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                parts = parts[: len(parts) - node.level + 1]
                base = ".".join(parts + ([node.module] if node.module else []))
            for alias in node.names:
                yield base, alias.name


def _import_graph() -> tuple:
    """The directed graph of imports between the project's modules, and the private imports of the
    applications (an underscored fgraph module or name imported by kalman or i2c)."""
    mods = _modules()
    g = nx.DiGraph()
    g.add_nodes_from(mods)
    private = []
    for mod, path in mods.items():
        for target, name in _imports(path, mod):
            full = f"{target}.{name}" if name else None
            dep = full if full in mods else target if target in mods else None
            if dep is not None and dep != mod:
                g.add_edge(mod, dep)
            if mod.split(".")[0] in ("kalman", "i2c") and target.split(".")[0] == "fgraph":
                if any(part.startswith("_") for part in target.split(".")) or (name or "").startswith("_"):
                    private.append(f"{mod} imports {target}{':' + name if name else ''}")
    return g, private


def _layer(module: str) -> int:
    best, rank = -1, None
    for k, prefixes in enumerate(LAYERS):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and len(p) > best:
                best, rank = len(p), k
    assert rank is not None, f"module {module} has no layer: add it to LAYERS"
    return rank


def test_no_module_imports_a_layer_above_its_own():
    g, _ = _import_graph()
    upward = [f"{a} (layer {_layer(a)}) imports {b} (layer {_layer(b)})"
              for a, b in g.edges if _layer(b) > _layer(a)]
    assert not upward, "\n".join(upward)


def test_there_is_no_import_cycle():
    g, _ = _import_graph()
    cycles = [sorted(c) for c in nx.strongly_connected_components(g) if len(c) > 1]
    assert not cycles, f"import cycles: {cycles}"


def test_applications_use_only_public_fgraph_names():
    _, private = _import_graph()
    assert not private, "\n".join(private)


@pytest.mark.parametrize("package", PACKAGES)
def test_no_module_is_longer_than_600_lines(package):
    long = [f"{p.relative_to(ROOT)}: {n} lines" for p in sorted((ROOT / package).rglob("*.py"))
            if (n := len(p.read_text().splitlines())) > MAX_LINES]
    assert not long, "\n".join(long)


def test_the_checker_sees_a_cycle_and_an_upward_import():
    """The checks above can fail: a made-up pair of modules importing each other is a cycle, and an
    import from the messages layer into the chain layer goes upward."""
    g = nx.DiGraph([("fgraph.messages.a", "fgraph.chain.b"), ("fgraph.chain.b", "fgraph.messages.a")])
    assert [c for c in nx.strongly_connected_components(g) if len(c) > 1]
    assert _layer("fgraph.chain.b") > _layer("fgraph.messages.a")
