"""The package's shape (docs/architecture.md): arrows run one way, no import circle, no
arrow back up through a package face, no private name crossing a module, every source file
one job and under 400 lines. Checked on the import statements of the sources (lazy imports
inside functions count), so that a change against the layout fails here."""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "safehull"
SOURCES = sorted(PACKAGE.rglob("*.py"))
MAX_LINES = 400


def _module(path: Path) -> str:
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(("safehull", *parts))


MODULES = {_module(p): p for p in SOURCES}


@cache
def _import_nodes(path: Path) -> list[tuple[str, list[str]]]:
    """(imported module, names taken from it) for every import statement of a file."""
    out = []
    is_package = path.name == "__init__.py"
    here = _module(path).split(".")
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.extend((alias.name, []) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here if is_package else here[:-1]
                base = base[: len(base) - (node.level - 1)]
                name = ".".join(base + (node.module.split(".") if node.module else []))
            else:
                name = node.module
            out.append((name, [alias.name for alias in node.names]))
    return out


def _safehull_targets(path: Path) -> set[str]:
    """The safehull modules a file imports (``from pkg import mod`` names the module)."""
    out = set()
    for name, names in _import_nodes(path):
        if name != "safehull" and not name.startswith("safehull."):
            continue
        sub = [f"{name}.{n}" for n in names if f"{name}.{n}" in MODULES]
        out.update(sub)
        if len(sub) < len(names) or not names:
            out.add(name)
    return out


def _third_party(path: Path) -> set[str]:
    return {name.split(".")[0] for name, _ in _import_nodes(path)}


def _all_imports(path: Path) -> set[str]:
    return _safehull_targets(path) | _third_party(path)


RULES = [
    # (sources, what they must not import)
    # control/ is the lower floor: the controller a real follower runs, nothing of the
    # simulated world, of files or of views
    ("control", ("safehull.plant", "safehull.sim", "safehull.scenario", "safehull.config",
                 "safehull.results", "safehull.run", "safehull.views", "safehull.station",
                 "safehull.cli", "safehull.neighbours", "pydantic", "matplotlib", "plotly")),
    ("plant", ("safehull.control", "safehull.sim", "safehull.scenario", "safehull.config",
               "safehull.results", "safehull.run", "pydantic")),
    # the simulator reads a Scenario's derived design, never the file format; it does not
    # know results, metrics or views
    ("sim", ("safehull.scenario", "safehull.config", "pydantic", "safehull.results",
             "safehull.run", "safehull.metrics", "safehull.views", "safehull.station",
             "safehull.cli")),
    ("scenario", ("safehull.sim", "safehull.run", "safehull.results", "safehull.views",
                  "safehull.station", "safehull.cli", "matplotlib", "plotly")),
    ("config", ("safehull.scenario", "safehull.sim", "safehull.control", "safehull.run",
                "safehull.results", "safehull.views", "safehull.station", "safehull.cli")),
    ("metrics", ("safehull.sim.engine", "safehull.sim.loop", "safehull.sim.drive",
                 "safehull.config", "safehull.views", "pydantic")),
    ("results", ("safehull.views", "safehull.sim", "safehull.run", "safehull.station",
                 "matplotlib", "plotly")),
    ("station/record.py", ("safehull.station.station", "pydantic")),
    # views read results, never the simulator or the file format
    ("views", ("safehull.sim", "safehull.scenario", "safehull.config", "safehull.run",
               "safehull.station", "safehull.cli")),
    ("views/report.py", ("matplotlib",)),
    ("views/report_figure.py", ("matplotlib",)),
    ("views/animate.py", ("plotly",)),
    ("views/figures.py", ("plotly",)),
    # the command line is the top floor: nothing imports it
    ("control", ("safehull.cli",)),
]  # fmt: skip


@pytest.mark.parametrize("where, forbidden", RULES)
def test_no_import_against_the_arrows(where, forbidden):
    root = PACKAGE / where
    files = [root] if root.is_file() else sorted(root.rglob("*.py"))
    assert files
    for path in files:
        for name in _all_imports(path):
            assert not any(name == f or name.startswith(f + ".") for f in forbidden), (
                f"{path.relative_to(PACKAGE)} imports {name}"
            )


def test_nothing_imports_the_command_line():
    for path in SOURCES:
        if path.relative_to(PACKAGE).parts[0] in ("cli", "__main__.py"):
            continue
        for name in _safehull_targets(path):
            assert not name.startswith("safehull.cli"), (
                f"{path.relative_to(PACKAGE)} imports {name}"
            )


def test_no_arrow_back_up_through_a_package_face():
    """A module never imports the ``__init__`` of a package it lives in (the package face
    imports its rooms, so the arrow would point back up)."""
    for path in SOURCES:
        module = _module(path)
        parents = {".".join(module.split(".")[:k]) for k in range(1, module.count(".") + 1)}
        if path.name == "__init__.py":
            parents.discard(module)
            parents -= {module}
        for name in _safehull_targets(path):
            assert name not in parents, f"{path.relative_to(PACKAGE)} imports its face {name}"


def _graph() -> dict[str, set[str]]:
    graph = {}
    for module, path in MODULES.items():
        edges = set()
        for name in _safehull_targets(path):
            # importing a.b.c runs a/__init__ and a/b/__init__ first
            parts = name.split(".")
            edges.update(".".join(parts[:k]) for k in range(1, len(parts) + 1))
        # a module's own packages have run their faces before it: no edge back to them
        edges -= {".".join(module.split(".")[:k]) for k in range(1, module.count(".") + 2)}
        graph[module] = {e for e in edges if e in MODULES}
    return graph


def test_no_import_circle():
    graph = _graph()
    index, low, stack, on_stack, circles = {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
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
            if len(component) > 1:
                circles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert not circles, circles


def test_the_circle_check_finds_a_circle():
    """The check above can fail: Tarjan on a hand-made graph with one circle."""
    global _graph
    real = _graph
    try:
        _graph = lambda: {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}  # noqa: E731
        with pytest.raises(AssertionError, match="'a', 'b', 'c'"):
            test_no_import_circle()
    finally:
        _graph = real


def test_no_private_name_crosses_a_module():
    for path in SOURCES:
        for name, names in _import_nodes(path):
            if name == "safehull" or name.startswith("safehull."):
                private = [
                    n
                    for n in names
                    if n.startswith("_") and n != "__version__" and f"{name}.{n}" not in MODULES
                ]
                assert not private, f"{path.relative_to(PACKAGE)} imports {private} from {name}"


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_every_source_file_is_small(path):
    lines = len(path.read_text().splitlines())
    assert lines <= MAX_LINES, f"{path.relative_to(PACKAGE)}: {lines} lines"


def _config_reads(path: Path) -> list[int]:
    """Lines where a source reads an object's ``.config`` (a Scenario's file tree)."""
    tree = ast.parse(path.read_text())
    return [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Attribute) and n.attr == "config"]


def test_only_the_scenario_reads_the_configuration_tree():
    """After loading the Scenario is the only source: nobody outside config/ and scenario/
    reads ``scenario.config`` (numba's own config in _numba_cache.py is another thing)."""
    allowed = {"config", "scenario", "_numba_cache.py"}
    for path in SOURCES:
        if path.relative_to(PACKAGE).parts[0] in allowed:
            continue
        assert not _config_reads(path), f"{path.relative_to(PACKAGE)}: {_config_reads(path)}"
    assert _config_reads(PACKAGE / "scenario" / "model.py")  # the check sees such reads


def _compiled_functions(path: Path):
    """(name, keywords) of every function a file compiles with ``nb.njit(...)``."""
    for node in ast.walk(ast.parse(path.read_text())):
        if not isinstance(node, ast.FunctionDef):
            continue
        for deco in node.decorator_list:
            if isinstance(deco, ast.Call) and ast.unparse(deco.func) in ("nb.njit", "numba.njit"):
                yield node.name, {k.arg: ast.literal_eval(k.value) for k in deco.keywords}


def test_every_compiled_function_says_how_it_is_inlined():
    """docs/design.md, decision 38: numba hands a caller's flags to the callees it compiles
    on the way, so a called function that does not say ``forceinline`` would be compiled
    for LLVM inlining or not depending on which caller reached it first; the blocks that
    LLVM inlines say ``_nrt=False`` for the same reason (the loop's code, whoever compiles
    them)."""
    unsaid, counted, forced = [], [], []
    for path in SOURCES:
        for name, keywords in _compiled_functions(path):
            where = f"{_module(path)}.{name}"
            if keywords.get("inline") == "always":
                continue
            if "forceinline" not in keywords:
                unsaid.append(where)
            elif keywords["forceinline"]:
                forced.append(where)
                if keywords.get("_nrt", True):
                    counted.append(where)
    assert unsaid == [] and counted == []
    assert sorted(forced) == ["safehull.control.follower.follower_law",
                              "safehull.sim.loop.finish_step"]  # fmt: skip


def _modules_after(statement: str) -> set[str]:
    import subprocess
    import sys

    code = f"import sys; {statement}; print(' '.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True).stdout  # fmt: skip
    return set(out.split())


def test_a_room_imports_only_what_it_needs_not_the_whole_face():
    """The package face imports its public names on first use: a simulated vehicle (one
    process per vehicle in every flight) and the command line start without the scenario
    model, the simulator's run or scipy.optimize (the vehicle without the metrics either)."""
    # (scipy's own package numba imports; its optimize, which the metrics use, is heavy)
    heavy = {"scipy.optimize", "pydantic", "matplotlib", "plotly", "safehull.run",
             "safehull.scenario"}  # fmt: skip
    assert not heavy & _modules_after("import safehull.cli.main")
    vehicle = _modules_after("import safehull.station.vehicle_sim")
    assert not (heavy | {"h5py", "safehull.metrics", "safehull.sim"}) & vehicle


def test_the_public_names_are_the_rooms_objects():
    import importlib

    import safehull

    assert set(safehull.__all__) - {"__version__"} == set(safehull._PUBLIC)
    for name in safehull.__all__:
        value = getattr(safehull, name)
        if name != "__version__":
            assert value is getattr(importlib.import_module(safehull._PUBLIC[name]), name)
    assert safehull.views.__name__ == "safehull.views"  # a room, as before
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        safehull.nope  # noqa: B018
