"""The package's layering: no import cycle between its modules (lazy imports inside functions included), no library
module importing the CLI, and no project path spelled outside project.py.

Run by hand: ``python tests/test_layering.py`` prints the module graph's cycles (none) and the CLI imports."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import networkx as nx

PKG = Path(__file__).resolve().parents[1] / "src" / "vmorals_cli"


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in PKG.rglob("*.py")}


def _resolve(current: str, is_pkg: bool, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = current.split(".")
    base = base if is_pkg else base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def import_graph() -> nx.DiGraph:
    """Module -> module it imports (anywhere in the file), within vmorals_cli."""
    mods = _modules()
    g = nx.DiGraph()
    g.add_nodes_from(mods)
    for name, path in mods.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        is_pkg = path.name == "__init__.py"
        for node in ast.walk(tree):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(name, is_pkg, node)
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            for t in targets:
                while t and t not in mods:
                    t = t.rpartition(".")[0]
                # a package's __init__ is not an edge target: importing a.b.c runs a/__init__ only for its side effects
                if t and t != name and mods[t].name != "__init__.py":
                    g.add_edge(name, t)
    return g


def test_no_import_cycle():
    cycles = [sorted(c) for c in nx.strongly_connected_components(import_graph()) if len(c) > 1]
    assert cycles == []


def test_library_does_not_import_the_cli():
    g = import_graph()
    cli_side = ("vmorals_cli.cli", "vmorals_cli.__main__")  # `python -m vmorals_cli` is the CLI too
    bad = [(a, b) for a, b in g.edges if b.startswith("vmorals_cli.cli") and not a.startswith(cli_side)]
    assert bad == []


FILE_NAME = re.compile(r"""["']\.?[\w{}-][\w.{}-]*\.(npz|json|png|pt|csv|dot)["']""")


def test_project_file_names_only_in_project_py():
    """Project file names ("latents.npz", "roa.json", ...) are spelled only in project.py's FILES table."""
    allowed_suffix_lists = re.compile(r"SUFFIXES|LABEL_FILE_NAMES|imencode")
    found = []
    for name, path in _modules().items():
        if name == "vmorals_cli.project":
            continue
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if FILE_NAME.search(line) and not allowed_suffix_lists.search(line) and not line.lstrip().startswith("#"):
                found.append(f"{path.name}:{i}: {line.strip()}")
    assert found == []


if __name__ == "__main__":
    graph = import_graph()
    print(f"{graph.number_of_nodes()} modules, {graph.number_of_edges()} imports")
    print("cycles:", [sorted(c) for c in nx.strongly_connected_components(graph) if len(c) > 1] or "none")
