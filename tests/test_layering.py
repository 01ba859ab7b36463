"""The package's layering, as ``planner3d/__init__.py`` states it, measured from the imports.

Every module's imports are parsed with ``ast`` (module level and inside functions alike), each
imported ``planner3d`` module is mapped to its package, and a package may import only packages of
a lower layer (``LAYERS``, lowest first; packages within one layer do not import each other). A
strict order also rules out cycles between packages; the cycle check below says which packages
form one should ``LAYERS`` ever be loosened.
"""

from __future__ import annotations

import ast
from pathlib import Path

import planner3d

PACKAGE = Path(planner3d.__file__).parent

#: Lowest first. One tuple is one layer; mirrors the package docstring.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors",),  # foundation: the exception family
    ("paths", "safe_files"),  # foundation: where bundled files are, case names; reading only regular files, bounded
    ("geometry",),  # core: multiple-view geometry, transforms, marker sets
    ("arm",),  # core: the arm, its kinematics and its joint read-out grid
    ("detection", "targeting"),  # core: image features; registration and the miss
    ("io",),  # files: marker files, recorded cases, images
    ("simulate", "rehearsal"),  # the simulated theatre (writes recorded cases); scoring and history
    ("workflow",),  # the planner's steps over core and io
    ("readout",),  # edge: the arm's serial line
    ("viewer",),  # edge: the browser viewer
    ("bench",),  # edge: benchmarks and the simulated surgeon who drives the workflow
    ("cli",),  # edge: the command line
    ("__main__",),
)
LAYER_OF = {name: rank for rank, names in enumerate(LAYERS) for name in names}
#: Third-party packages only an edge may import (the core stays numpy / scipy / OpenCV).
EDGE_ONLY = {"viser": {"viewer", "bench", "cli"}, "serial": {"readout", "bench", "cli"}}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _package_of(module: str) -> str:
    """``planner3d.geometry.camera`` -> ``geometry``; ``planner3d.errors`` -> ``errors``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _imports(path: Path, text: str | None = None) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import statement in the file (or ``text``), at any depth."""
    tree = ast.parse(path.read_text(encoding="utf-8") if text is None else text, filename=str(path))
    here = _module_name(path).split(".")
    package = here if path.name == "__init__.py" else here[:-1]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                found.append((node.lineno, ".".join(base + ([node.module] if node.module else []))))
            else:
                found.append((node.lineno, node.module or ""))
    return sorted(found)


def _sources() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def _package_edges() -> dict[tuple[str, str], list[str]]:
    edges: dict[tuple[str, str], list[str]] = {}
    for path in _sources():
        mine = _package_of(_module_name(path))
        for line, module in _imports(path):
            if module.startswith("planner3d.") and (theirs := _package_of(module)) != mine:
                edges.setdefault((mine, theirs), []).append(
                    f"{path.relative_to(PACKAGE.parent)}:{line} imports {module}"
                )
    return edges


def test_every_package_has_a_layer():
    packages = {_package_of(_module_name(p)) for p in _sources()} - {""}
    assert packages - set(LAYER_OF) == set(), "give the new package a layer in LAYERS and the package docstring"


def test_no_module_imports_against_the_layering():
    violations = [
        f"{where}  ({mine}, layer {LAYER_OF[mine]}, may not import {theirs}, layer {LAYER_OF[theirs]})"
        for (mine, theirs), places in sorted(_package_edges().items())
        if mine in LAYER_OF and theirs in LAYER_OF and LAYER_OF[theirs] >= LAYER_OF[mine]
        for where in places
    ]
    assert not violations, "imports against the layering:\n" + "\n".join(violations)


def test_no_cycle_between_packages():
    graph: dict[str, set[str]] = {}
    for mine, theirs in _package_edges():
        graph.setdefault(mine, set()).add(theirs)
    state: dict[str, int] = {}  # 1 on the path, 2 done
    cycles = []

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                cycles.append(" -> ".join(path[path.index(nxt) :] + [node, nxt]) if nxt in path else f"{node} -> {nxt}")
            elif nxt not in state:
                visit(nxt, path + [node])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [])
    assert not cycles, "cycles between packages:\n" + "\n".join(cycles)


def test_gui_and_serial_libraries_stay_in_the_edges():
    violations = []
    for path in _sources():
        mine = _package_of(_module_name(path))
        for line, module in _imports(path):
            allowed = EDGE_ONLY.get(module.split(".")[0])
            if allowed is not None and mine not in allowed:
                violations.append(f"{path.relative_to(PACKAGE.parent)}:{line} imports {module}")
    assert not violations, "GUI / serial imports outside the edges:\n" + "\n".join(violations)


def test_the_checker_sees_function_level_and_relative_imports():
    """The scanner itself: an import inside a function and a relative import are both found."""
    probe = PACKAGE / "geometry" / "probe.py"  # not read: the text is given
    text = (
        "import numpy\ndef f():\n    from planner3d.workflow import plan\nfrom ..io import case\nfrom . import camera\n"
    )
    found = _imports(probe, text)
    assert found == [(1, "numpy"), (3, "planner3d.workflow"), (4, "planner3d.io"), (5, "planner3d.geometry")]
    assert [LAYER_OF[_package_of(m)] >= LAYER_OF["geometry"] for _, m in found[1:3]] == [True, True]
