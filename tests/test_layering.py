"""The package's layering, as ``planner3d/__init__.py`` states it, measured from the imports.

Every module's imports are parsed with ``ast`` (module level and inside functions alike): ``import
planner3d.x``, ``from planner3d import x``, relative ``from .. import x``, and
``importlib.import_module("planner3d.x")`` (or ``import_module`` / ``__import__``, with a literal
name or an f-string's literal prefix). Each is resolved to the longest existing module it names,
then mapped to its package. A package may import only packages of a lower layer (``LAYERS``,
lowest first; packages within one layer do not import each other), and no module may take part in
an import cycle, within a package or across packages (a strict layer order alone cannot see a cycle
inside one package).

The checker works on a mapping module name -> source text, so the tests at the end feed it probes
(synthetic modules placed in ``geometry/``) and show that each kind of import against the layering,
and a cycle inside a package, fails it.
"""

from __future__ import annotations

import ast
import functools
import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest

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
#: Module cycles known and being fixed on another branch, each as the module prefixes it may span
#: (a cycle is excused only when every module in it falls under them). io.case <-> io.calibration_files,
#: since the split of io/case.py io.case.model <-> io.case.serialise: developer "hostile" (issue 18
#: item 5; not fixed on that branch at the time of writing). Remove once fixed: a test says when.
KNOWN_CYCLES: tuple[tuple[str, ...], ...] = (("planner3d.io.case", "planner3d.io.calibration_files"),)
#: The functions that import a module named by a string.
DYNAMIC_IMPORTS = {"import_module", "__import__"}


@dataclass(frozen=True)
class Source:
    """One module: its dotted name, whether it is a package's ``__init__``, where it is shown, its text."""

    module: str
    is_package: bool
    where: str
    text: str


@dataclass(frozen=True)
class Import:
    """One import: its line, the module name as written (absolute), whether the name is only a prefix."""

    line: int
    name: str
    prefix_only: bool = False  # an f-string's literal part: "planner3d.bench." + something


def read_tree(package_dir: Path) -> dict[str, Source]:
    """module name -> Source for every ``.py`` file under ``package_dir`` (a copy of ``planner3d/``)."""
    found = {}
    for path in sorted(package_dir.rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        parts = list(path.relative_to(package_dir.parent).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        module = ".".join(parts[:-1] if is_package else parts)
        where = str(path.relative_to(package_dir.parent))
        found[module] = Source(module, is_package, where, path.read_text(encoding="utf-8"))
    return found


def with_probes(sources: dict[str, Source], probes: dict[str, str]) -> dict[str, Source]:
    """``sources`` plus synthetic modules: name (``planner3d.geometry.probe``) -> text."""
    extra = {m: Source(m, False, m.replace(".", "/") + ".py", text) for m, text in probes.items()}
    return {**sources, **extra}


def _literal_name(node: ast.expr) -> tuple[str, bool] | None:
    """The module name a dynamic import's argument gives: (name, prefix only), or None if not literal."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value, False
    if isinstance(node, ast.JoinedStr) and node.values and isinstance(node.values[0], ast.Constant):
        return str(node.values[0].value), True
    return None


def _called_name(node: ast.Call) -> str:
    func = node.func
    return func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else ""


@functools.cache  # the same modules are parsed for every probe
def imports_of(source: Source) -> tuple[Import, ...]:
    """Every import in the module, absolute, at any depth; a dynamic import of a non-literal name is
    returned as the name ``"?"`` (the checker cannot follow it)."""
    tree = ast.parse(source.text, filename=source.where)
    here = source.module.split(".")
    package = here if source.is_package else here[:-1]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [Import(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ".".join(package[: len(package) - node.level + 1] + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            # `from X import a` imports X, and X.a when a is a submodule (resolved against the tree later)
            found += [Import(node.lineno, base if a.name == "*" else f"{base}.{a.name}") for a in node.names]
        elif isinstance(node, ast.Call) and _called_name(node) in DYNAMIC_IMPORTS and node.args:
            literal = _literal_name(node.args[0])
            if literal is None:
                found.append(Import(node.lineno, "?"))
                continue
            name, prefix_only = literal
            if name.startswith("."):  # import_module(".x", package): relative to this module's package
                level = len(name) - len(name.lstrip("."))
                name = ".".join(package[: len(package) - level + 1] + ([name.lstrip(".")] if name.strip(".") else []))
            found.append(Import(node.lineno, name.rstrip("."), prefix_only))
    return tuple(sorted(found, key=lambda i: (i.line, i.name)))


def resolve(name: str, modules: set[str]) -> str:
    """The longest prefix of ``name`` that is a module of the tree (``planner3d.io.case.load_case``
    -> ``planner3d.io.case``); the name itself when none is."""
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        if ".".join(parts[:n]) in modules:
            return ".".join(parts[:n])
    return name


def package_of(module: str) -> str:
    """``planner3d.geometry.camera`` -> ``geometry``; ``planner3d.errors`` -> ``errors``; ``planner3d`` -> ``""``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "planner3d" else ""


def module_edges(sources: dict[str, Source]) -> dict[tuple[str, str], list[str]]:
    """(importing module, imported planner3d module) -> where, for every import of ``planner3d``
    (dynamic imports with only a literal prefix give the prefix's module: a package)."""
    modules = set(sources)
    edges: dict[tuple[str, str], list[str]] = {}
    for source in sources.values():
        for imp in imports_of(source):
            if imp.name == "planner3d" or imp.name.startswith("planner3d."):
                theirs = resolve(imp.name, modules)
                if theirs != source.module:
                    edges.setdefault((source.module, theirs), []).append(
                        f"{source.where}:{imp.line} imports {imp.name}"
                    )
    return edges


def layering_violations(sources: dict[str, Source]) -> list[str]:
    found = []
    for (mine, theirs), places in sorted(module_edges(sources).items()):
        a, b = package_of(mine), package_of(theirs)
        if a == b:
            continue
        if a in LAYER_OF and b in LAYER_OF and LAYER_OF[b] >= LAYER_OF[a]:
            found += [f"{w}  ({a}, layer {LAYER_OF[a]}, may not import {b}, layer {LAYER_OF[b]})" for w in places]
    return found


def import_cycles(sources: dict[str, Source]) -> list[list[str]]:
    """The module cycles: each strongly connected component of more than one module (Tarjan), sorted."""
    graph: dict[str, set[str]] = {m: set() for m in sources}
    for mine, theirs in module_edges(sources):
        if theirs in graph:
            graph[mine].add(theirs)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components = []

    def visit(node: str) -> None:  # recursion depth is bounded by the module count (~200)
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(graph[node]):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                top = stack.pop()
                on_stack.discard(top)
                component.append(top)
                if top == node:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return sorted(components)


def _known(cycle: list[str]) -> bool:
    under = lambda module, prefix: module == prefix or module.startswith(prefix + ".")
    return any(all(any(under(m, p) for p in prefixes) for m in cycle) for prefixes in KNOWN_CYCLES)


def unknown_cycles(sources: dict[str, Source]) -> list[str]:
    edges = module_edges(sources)
    return [
        " <-> ".join(cycle)
        + ": "
        + "; ".join(w for (a, b), places in sorted(edges.items()) if a in cycle and b in cycle for w in places)
        for cycle in import_cycles(sources)
        if not _known(cycle)
    ]


def unfollowable_imports(sources: dict[str, Source]) -> list[str]:
    """Dynamic imports whose module the checker cannot tell: no literal name, or a literal prefix
    shorter than ``planner3d.PACKAGE.``."""
    found = []
    for source in sources.values():
        for imp in imports_of(source):
            if imp.name == "?" or (imp.prefix_only and imp.name.startswith("planner3d") and not package_of(imp.name)):
                found.append(f"{source.where}:{imp.line}")
    return found


@pytest.fixture(scope="module")
def tree() -> dict[str, Source]:
    return read_tree(PACKAGE)


def test_every_package_has_a_layer(tree):
    packages = {package_of(m) for m in tree} - {""}
    assert packages - set(LAYER_OF) == set(), "give the new package a layer in LAYERS and the package docstring"


def test_no_module_imports_against_the_layering(tree):
    violations = layering_violations(tree)
    assert not violations, "imports against the layering:\n" + "\n".join(violations)


def test_no_import_cycle_between_modules(tree):
    cycles = unknown_cycles(tree)
    assert not cycles, "import cycles (a module imports, at last, itself):\n" + "\n".join(cycles)


def test_the_known_cycles_are_still_there(tree):
    """An excused cycle that is gone is removed from KNOWN_CYCLES (so it cannot come back unseen)."""
    known = [c for c in import_cycles(tree) if _known(c)]
    assert len(known) == len(KNOWN_CYCLES), f"fixed: remove it from KNOWN_CYCLES (found {known})"


def test_every_dynamic_import_names_its_package(tree):
    unseen = unfollowable_imports(tree)
    assert not unseen, "dynamic imports the layering check cannot follow:\n" + "\n".join(unseen)


def test_gui_and_serial_libraries_stay_in_the_edges(tree):
    violations = []
    for source in tree.values():
        mine = package_of(source.module)
        for imp in imports_of(source):
            allowed = EDGE_ONLY.get(imp.name.split(".")[0])
            if allowed is not None and mine not in allowed:
                violations.append(f"{source.where}:{imp.line} imports {imp.name}")
    assert not violations, "GUI / serial imports outside the edges:\n" + "\n".join(violations)


# The checker itself: probes in geometry/ (the lowest package with a layer above it), one kind each.
PROBES_AGAINST_THE_LAYERING = {
    "absolute": "import planner3d.workflow.plan\n",
    "from the package root": "from planner3d import workflow\n",
    "from a package": "from planner3d.workflow import plan\n",
    "inside a function": "def f():\n    from planner3d.viewer.session import PlanningSession\n",
    "relative, a package": "from .. import viewer\n",
    "relative, a module": "from ..io import case\n",
    "relative, from a module": "from ..io.case import load_case\n",
    "importlib.import_module": 'import importlib\nimportlib.import_module("planner3d.workflow.plan")\n',
    "import_module, by name": 'from importlib import import_module\nimport_module("planner3d.cli")\n',
    "import_module, an f-string": 'import importlib\nimportlib.import_module(f"planner3d.bench.{1}")\n',
    "import_module, relative": 'import importlib\nimportlib.import_module("..workflow", __package__)\n',
    "__import__": '__import__("planner3d.viewer")\n',
}


@pytest.mark.parametrize("kind", list(PROBES_AGAINST_THE_LAYERING))
def test_a_probe_importing_upwards_fails_the_layering(tree, kind):
    probed = with_probes(tree, {"planner3d.geometry.probe": PROBES_AGAINST_THE_LAYERING[kind]})
    assert layering_violations(tree) == []
    found = layering_violations(probed)
    assert len(found) == 1 and found[0].startswith("planner3d/geometry/probe.py:"), found
    assert "geometry, layer 2, may not import" in found[0]


def test_a_probe_importing_downwards_or_sideways_within_its_package_passes(tree):
    text = "from . import camera\nfrom .transforms import invert_rigid\nfrom planner3d.errors import PlannerError\n"
    probed = with_probes(tree, {"planner3d.geometry.probe": text})
    assert layering_violations(probed) == []
    edges = {b for a, b in module_edges(probed) if a == "planner3d.geometry.probe"}
    assert edges == {"planner3d.geometry.camera", "planner3d.geometry.transforms", "planner3d.errors"}


def test_a_cycle_inside_a_package_fails(tree):
    probed = with_probes(
        tree,
        {
            "planner3d.geometry.probe_a": "from planner3d.geometry import probe_b\n",
            "planner3d.geometry.probe_b": "def f():\n    from .probe_c import g\n",
            "planner3d.geometry.probe_c": "from planner3d.geometry.probe_a import h\n",
        },
    )
    assert layering_violations(probed) == []  # one package: the layers cannot see it
    assert unknown_cycles(tree) == []
    cycles = unknown_cycles(probed)
    assert len(cycles) == 1, cycles
    assert cycles[0].startswith(
        "planner3d.geometry.probe_a <-> planner3d.geometry.probe_b <-> planner3d.geometry.probe_c"
    )


def test_a_dynamic_import_of_a_computed_name_fails(tree):
    probed = with_probes(tree, {"planner3d.geometry.probe": "import importlib\nimportlib.import_module(NAME)\n"})
    assert unfollowable_imports(probed) == ["planner3d/geometry/probe.py:2"]


def test_the_checker_finds_probes_placed_in_a_copy_of_the_package(tmp_path, tree):
    """The same, end to end: probes written into a copy of ``planner3d/`` read back by ``read_tree``."""
    copy = tmp_path / "planner3d"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    (copy / "geometry" / "probe_up.py").write_text("from planner3d import workflow\nfrom .. import viewer\n")
    (copy / "geometry" / "probe_a.py").write_text("from . import probe_b\n")
    (copy / "geometry" / "probe_b.py").write_text("import planner3d.geometry.probe_a\n")
    copied = read_tree(copy)
    assert set(copied) == set(tree) | {f"planner3d.geometry.{n}" for n in ("probe_up", "probe_a", "probe_b")}
    assert sorted(v.split("  ")[0] for v in layering_violations(copied)) == [
        "planner3d/geometry/probe_up.py:1 imports planner3d.workflow",
        "planner3d/geometry/probe_up.py:2 imports planner3d.viewer",
    ]
    assert [c.split(":")[0] for c in unknown_cycles(copied)] == [
        "planner3d.geometry.probe_a <-> planner3d.geometry.probe_b"
    ]
