"""Arrows run one way (README, Architecture): checked on the import statements of the
sources, so that a new import against the direction fails here."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "safehull"


def _imports(path: Path) -> set[str]:
    """safehull modules (dotted, relative to the package) and top-level third-party
    packages imported by a source file, at any depth (lazy imports count)."""
    module = path.relative_to(PACKAGE).with_suffix("").parts
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0:
                out.add(node.module.split(".")[0])
                continue
            base = list(module[: len(module) - node.level])
            target = ".".join(base + (node.module.split(".") if node.module else []))
            out.add("safehull." + target if target else "safehull")
    return out


RULES = [
    # (sources, what they must not import)
    ("control", ("safehull.plant", "safehull.engine", "safehull.scenario", "safehull.config",
                 "safehull.load", "safehull.checks", "safehull.results", "safehull.figures",
                 "safehull.recorder", "safehull.peer", "safehull.cli", "pydantic", "matplotlib")),
    ("plant", ("safehull.control", "safehull.engine", "safehull.scenario", "safehull.config",
               "safehull.results", "pydantic")),
    ("engine.py", ("safehull.scenario", "safehull.config", "safehull.load", "pydantic",
                   "safehull.results", "safehull.metrics", "safehull.peer")),
    ("plants.py", ("safehull.scenario", "safehull.config", "pydantic", "safehull.engine")),
    ("station/record.py", ("safehull.station.station", "pydantic")),
    ("recorder.py", ("safehull.scenario", "safehull.config", "pydantic", "safehull.engine")),
    ("metrics.py", ("safehull.engine",)),
    ("results.py", ("safehull.figures", "matplotlib", "plotly")),
    # the link model is part of the simulated world: it reads a config object, knows no
    # scenario, and the controllers do not know it
    ("comms.py", ("safehull.scenario", "safehull.config", "pydantic", "safehull.engine")),
    ("control", ("safehull.comms",)),
    # views read results, never the simulator
    ("report.py", ("safehull.engine", "safehull.scenario", "matplotlib")),
    ("animate.py", ("safehull.engine", "safehull.scenario", "plotly")),
    ("figures.py", ("safehull.engine", "safehull.scenario", "plotly")),
]  # fmt: skip


@pytest.mark.parametrize("where, forbidden", RULES)
def test_no_import_against_the_arrows(where, forbidden):
    root = PACKAGE / where
    files = [root] if root.is_file() else sorted(root.rglob("*.py"))
    assert files
    for path in files:
        for name in _imports(path):
            assert not any(name == f or name.startswith(f + ".") for f in forbidden), (
                f"{path.relative_to(PACKAGE)} imports {name}"
            )
