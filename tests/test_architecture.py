"""The architecture of mecaplan, checked on the import graph of planners/, sim/ and service/.

The graph is read from the source with `ast`, never by importing it: every module found by
walking the three folders (so a module added tomorrow is checked too), every `import` and
`from ... import` in it, also inside functions (lazy imports) and the literal names given to
`importlib.import_module`; not those under `if TYPE_CHECKING:` (they never run). `from pkg
import name` is an import of the module pkg.name when that module exists, else of pkg; relative
imports are resolved against the importing module's package.

Package `__init__` modules: `import a.b.c` runs a/__init__ and a/b/__init__ first, so the graph
has an edge to each of those packages too, except to the importer's own enclosing packages
(already initialised before the importer runs; that is not a dependency on their contents). An
`__init__` without imports has no edges out, so it can close no cycle. The layer rules look at
the modules an import names, not at the packages it initialises on the way.

The layers, lowest first (LAYERS below is the one table of them): a module may import from its
own layer or a lower one, never from a higher one.

    planners             the domain: geometry, robot, paths, control (no web, no storage)
    sim                  MuJoCo validation of the domain's plans
    service.formats      pure converters to the formats fleets speak (VDA 5050, ROS, GeoJSON)
    service.controllers  one plugin per controller
    service.contract     the pydantic wire models
    service.planning     the worker side: convert, pipeline, budget, render, pool, exports
    service.fleet        store, jobs, callbacks, maps, keys, settings
    service.study        a CLI front end (peer of the HTTP edge)
    service.http         the FastAPI edge: problems, deps, guard, auth, routes
    service.app          the one wiring point
    service.cli          the `mecaplan` command
    service.server       uvicorn
"""

from __future__ import annotations

import ast
import sys
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("planners", "sim", "service")

# The one table of layers, lowest first: (rank, package or module). A module belongs to the row
# with the longest prefix of its name; it may import only modules of a row of the same rank or a
# lower one. Rows of one rank are one layer ("service.study / service.http", "service.cli /
# server"). The root package `service` itself is no layer: its __init__ must stay import-free.
LAYERS: tuple[tuple[int, str], ...] = (
    (0, "planners"),
    (1, "sim"),
    (2, "service.formats"),
    (3, "service.controllers"),
    (4, "service.contract"),
    (5, "service.planning"),
    (6, "service.fleet"),
    (7, "service.study"),
    (7, "service.http"),
    (7, "service.vehicle"),
    (8, "service.app"),
    (9, "service.cli"),
    (9, "service.server"),
)
LAYERLESS = {"service"}  # root package __init__s with no row (and, checked, no imports)

# The web stack, which only the HTTP edge and the front ends that start it may import directly.
WEB = {"fastapi", "starlette", "uvicorn"}
WEB_ALLOWED = ("service.http", "service.app", "service.server", "service.cli")
PYDANTIC = {"pydantic", "pydantic_core", "pydantic_settings"}


# --- the graph ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Import:
    """One import statement's target, as written and as resolved."""

    importer: str
    line: int
    target: str  # the module named: a module of ours, or the dotted name of an external one
    internal: bool  # target is a module under planners/, sim/ or service/
    implied: tuple[str, ...]  # packages of ours it initialises on the way (for cycles only)

    @property
    def top(self) -> str:
        return self.target.split(".")[0]

    def __str__(self) -> str:
        return f"{self.importer} (line {self.line}) imports {self.target}"


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def find_modules(root: Path, packages: Iterable[str] = PACKAGES) -> dict[str, Path]:
    """Every module under the packages, by walking the tree: {dotted name: file}."""
    found = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            if "__pycache__" not in path.parts:
                found[module_name(path, root)] = path
    return found


def is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def import_statements(tree: ast.AST) -> Iterable[ast.stmt | ast.Call]:
    """Import nodes anywhere in the tree (functions too), less those under TYPE_CHECKING."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and is_type_checking(node.test):
            stack.extend(node.orelse)  # `else:` of `if TYPE_CHECKING:` does run
            continue
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
        elif isinstance(node, ast.Call) and dynamic_target(node) is not None:
            yield node
        stack.extend(ast.iter_child_nodes(node))


def dynamic_target(call: ast.Call) -> str | None:
    """The module of `importlib.import_module("x")` or `__import__("x")` when it is a literal."""
    func = call.func
    named = (isinstance(func, ast.Attribute) and func.attr == "import_module") or (
        isinstance(func, ast.Name) and func.id in {"import_module", "__import__"})
    if named and call.args and isinstance(call.args[0], ast.Constant):
        value = call.args[0].value
        if isinstance(value, str) and not value.startswith("."):
            return value
    return None


def base_package(importer: str, is_package: bool, level: int, module: str | None) -> str:
    """The absolute name `from <dots><module> import ...` starts from, in `importer`."""
    if level == 0:
        return module or ""
    package = importer.split(".") if is_package else importer.split(".")[:-1]
    if level - 1 > len(package) - 1:
        raise ValueError(f"{importer}: relative import beyond the top-level package")
    package = package[: len(package) - (level - 1)]
    return ".".join(package + ([module] if module else []))


def ancestors(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def resolved(importer: str, own: set[str], modules: dict[str, Path], target: str, line: int,
             explicit_package: bool = False) -> Import | None:
    """The Import of `target` by `importer`, or None for a mere initialisation of one of its
    enclosing packages (`own`)."""
    internal = target in modules
    if internal and target in own and not explicit_package:
        return None
    implied = tuple(a for a in ancestors(target) if a in modules and a not in own)
    return Import(importer, line, target, internal, implied)


def imports_of(importer: str, path: Path, modules: dict[str, Path]) -> Iterable[Import | None]:
    is_package = path.name == "__init__.py"
    own = set(ancestors(importer)) | ({importer} if is_package else set())
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    for node in import_statements(tree):
        if isinstance(node, ast.Call):
            yield resolved(importer, own, modules, dynamic_target(node), node.lineno)
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield resolved(importer, own, modules, alias.name, node.lineno, True)
        else:
            base = base_package(importer, is_package, node.level, node.module)
            for alias in node.names:
                if f"{base}.{alias.name}" in modules:
                    yield resolved(importer, own, modules, f"{base}.{alias.name}", node.lineno)
                else:  # a name defined in base (a module, or a package's __init__)
                    yield resolved(importer, own, modules, base, node.lineno, True)


def build_graph(root: Path, packages: Iterable[str] = PACKAGES
                ) -> tuple[dict[str, Path], list[Import]]:
    """The modules under `root`'s packages and every import they make."""
    modules = find_modules(root, packages)
    imports = [imp for importer, path in modules.items()
               for imp in imports_of(importer, path, modules) if imp is not None]
    return modules, imports


def edges(imports: Iterable[Import]) -> dict[str, dict[str, Import]]:
    """{importer: {imported module of ours: the first import that makes the edge}}."""
    graph: dict[str, dict[str, Import]] = {}
    for imp in imports:
        out = graph.setdefault(imp.importer, {})
        for target in (*imp.implied, imp.target) if imp.internal else imp.implied:
            if target != imp.importer:
                out.setdefault(target, imp)
    return graph


def cycles(nodes: Iterable[str], graph: dict[str, dict[str, Import]]) -> list[list[str]]:
    """One cycle through each strongly connected component that has one (Tarjan), each as
    [a, b, ..., a]."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    components: list[list[str]] = []
    counter = 0
    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))

    def visit(v: str) -> None:
        nonlocal counter
        index[v] = low[v] = counter
        counter += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, {})):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1 or v in graph.get(v, {}):
                components.append(sorted(component))

    for v in sorted(nodes):
        if v not in index:
            visit(v)
    return [cycle_in(component, graph) for component in components]


def cycle_in(component: list[str], graph: dict[str, dict[str, Import]]) -> list[str]:
    """A shortest cycle through the component's first module (breadth first)."""
    members, start = set(component), component[0]
    came_from: dict[str, str] = {}
    frontier = [start]
    while frontier:
        following = []
        for v in frontier:
            for w in sorted(graph.get(v, {})):
                if w not in members:
                    continue
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(came_from[path[-1]])
                    return [start, *reversed(path[:-1]), start] if v != start else [start, start]
                if w not in came_from:
                    came_from[w] = v
                    following.append(w)
        frontier = following
    raise AssertionError(f"no cycle in component {component}")


def show_cycle(cycle: list[str], graph: dict[str, dict[str, Import]]) -> str:
    steps = [f"{a} -> {b} (line {graph[a][b].line})" for a, b in zip(cycle, cycle[1:],
                                                                      strict=False)]
    return "cycle: " + " ; ".join(steps)


def layer_of(module: str) -> tuple[int, str] | None:
    best = None
    for rank, prefix in LAYERS:
        if (module == prefix or module.startswith(prefix + ".")) and (
                best is None or len(prefix) > len(best[1])):
            best = (rank, prefix)
    return best


def within(module: str, *prefixes: str) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


# --- the code under test --------------------------------------------------------------------

MODULES, IMPORTS = build_graph(ROOT)
GRAPH = edges(IMPORTS)


def report(violations: list[Import], rule: str) -> str:
    return f"{rule}:\n  " + "\n  ".join(map(str, violations))


def test_the_graph_sees_the_code():
    """Not vacuous: the walk finds the three packages' modules and their real imports."""
    assert {m.split(".")[0] for m in MODULES} == set(PACKAGES)
    assert len(MODULES) == sum(1 for p in PACKAGES for f in (ROOT / p).rglob("*.py")
                               if "__pycache__" not in f.parts)
    importers = {imp.importer for imp in IMPORTS if imp.internal}
    assert "service.app" in importers and any(m.startswith("sim.") for m in importers)
    assert any(imp.top == "fastapi" for imp in IMPORTS), "the edge's FastAPI imports are seen"
    # service.cli imports service.app inside a function: lazy imports are in the graph.
    assert "service.app" in GRAPH.get("service.cli", {})


def test_no_import_cycles():
    found = cycles(MODULES, GRAPH)
    assert not found, "\n".join(show_cycle(c, GRAPH) for c in found)


def test_every_module_has_a_layer():
    """A new package under service/ needs a row in LAYERS (a decision), not a silent pass."""
    missing = [m for m in MODULES if layer_of(m) is None and m not in LAYERLESS]
    assert not missing, f"modules in no row of LAYERS: {missing}"
    for root_package in LAYERLESS:
        own = [imp for imp in IMPORTS if imp.importer == root_package]
        assert not own, report(own, f"{root_package}/__init__.py has no layer, so no imports")


def test_layers_go_one_way():
    violations = []
    for imp in IMPORTS:
        if not imp.internal or imp.target in LAYERLESS:
            continue
        (rank, _), (target_rank, _) = layer_of(imp.importer), layer_of(imp.target)
        if target_rank > rank:
            violations.append(imp)
    assert not violations, report(violations, "imports of a higher layer (see LAYERS)")


def test_web_stack_only_at_the_http_edge():
    violations = [imp for imp in IMPORTS
                  if imp.top in WEB and not within(imp.importer, *WEB_ALLOWED)]
    assert not violations, report(violations, f"{sorted(WEB)} below the HTTP edge")


def test_planners_import_no_pydantic_service_or_sim():
    violations = [imp for imp in IMPORTS if within(imp.importer, "planners") and (
        imp.top in PYDANTIC | WEB or within(imp.target, "service", "sim"))]
    assert not violations, report(violations, "planners/ importing pydantic, web, service or sim")


def test_sim_imports_nothing_of_service():
    violations = [imp for imp in IMPORTS
                  if within(imp.importer, "sim") and within(imp.target, "service")]
    assert not violations, report(violations, "sim/ importing service/")


def test_formats_import_nothing_of_service_but_formats():
    violations = [imp for imp in IMPORTS if within(imp.importer, "service.formats")
                  and within(imp.target, "service") and not within(imp.target, "service.formats")]
    assert not violations, report(violations, "service/formats importing the rest of service/")


# --- the machinery itself, on a made-up tree (so the checks above cannot pass by being blind) --


def write(root: Path, files: dict[str, str]) -> None:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")


def test_builder_resolves_lazy_relative_and_package_imports(tmp_path):
    write(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/a.py": "from . import b\nfrom .sub import c\n",
        "pkg/b.py": "def f():\n    import pkg.sub.d\n",
        "pkg/sub/__init__.py": "from pkg.sub.c import VALUE\n",
        "pkg/sub/c.py": "VALUE = 1\nfrom typing import TYPE_CHECKING\n"
                        "if TYPE_CHECKING:\n    from pkg import a\nelse:\n    import json\n",
        "pkg/sub/d.py": "from ..b import f\nimport importlib\n"
                        "importlib.import_module('pkg.sub.c')\nfrom pkg.sub import VALUE\n",
    })
    modules, imports = build_graph(tmp_path, ["pkg"])
    assert set(modules) == {"pkg", "pkg.a", "pkg.b", "pkg.sub", "pkg.sub.c", "pkg.sub.d"}
    graph = edges(imports)
    assert set(graph["pkg.a"]) == {"pkg.b", "pkg.sub", "pkg.sub.c"}  # pkg.sub initialised
    assert set(graph["pkg.b"]) == {"pkg.sub", "pkg.sub.d"}  # lazy, and its package
    assert set(graph["pkg.sub"]) == {"pkg.sub.c"}
    assert "pkg.sub.c" not in graph or not graph["pkg.sub.c"]  # TYPE_CHECKING skipped
    assert any(i.importer == "pkg.sub.c" and i.target == "json" for i in imports)  # the else
    # d: ..b, the literal import_module, and `from pkg.sub import VALUE` (its own package's
    # contents: a real edge to the __init__, unlike the initialisation of its own package).
    assert set(graph["pkg.sub.d"]) == {"pkg.b", "pkg.sub.c", "pkg.sub"}
    # b -> d lazily, d -> b: one cycle; c -> a -> c would be another, but only under
    # TYPE_CHECKING.
    assert cycles(modules, graph) == [["pkg.b", "pkg.sub.d", "pkg.b"]]


def test_builder_finds_a_two_module_cycle_and_none_in_a_tree(tmp_path):
    write(tmp_path, {"p/__init__.py": "", "p/x.py": "import p.y\n",
                     "p/y.py": "def g():\n    from p import x\n", "p/z.py": "import p.x\n"})
    modules, imports = build_graph(tmp_path, ["p"])
    graph = edges(imports)
    assert cycles(modules, graph) == [["p.x", "p.y", "p.x"]]
    write(tmp_path, {"p/y.py": "import os\n"})
    modules, imports = build_graph(tmp_path, ["p"])
    assert cycles(modules, edges(imports)) == []


def test_layer_table_rows():
    assert layer_of("service.http.routes.plans") == (7, "service.http")
    assert layer_of("service.formats.vda5050") == (2, "service.formats")
    assert layer_of("service.fleet") == (6, "service.fleet")
    assert layer_of("service.cli") == (9, "service.cli")
    assert layer_of("service.apps") is None and layer_of("service") is None
    ranks = [rank for rank, _ in LAYERS]
    assert ranks == sorted(ranks), "LAYERS is written lowest first"


@pytest.mark.parametrize("prefix", [p for _, p in LAYERS])
def test_each_layer_row_names_code(prefix):
    """A row that matches no module is a stale table."""
    assert any(within(m, prefix) for m in MODULES), f"LAYERS row {prefix!r} matches nothing"
