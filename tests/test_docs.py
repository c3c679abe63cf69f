"""What the code and the docs cite exists in the repository: every "erratum N" (and
"errata N-M") is an item of docs/design.md's numbered list, every relative link of a
Markdown page points at a file, and every module docs/architecture.md names exists."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DESIGN = ROOT / "docs" / "design.md"
CITING = sorted(
    [*ROOT.glob("src/**/*.py"), *ROOT.glob("src/**/*.toml"), *ROOT.glob("tests/**/*.py"),
     *ROOT.glob("benchmarks/*.py"), *ROOT.glob("docs/*.md"), ROOT / "README.md"]
)  # fmt: skip
PAGES = sorted([*ROOT.glob("docs/*.md"), ROOT / "README.md"])


def design_items() -> set[int]:
    """The numbers of docs/design.md's numbered list items (the errata and decisions)."""
    return {int(m) for m in re.findall(r"^(\d+)\. \*\*", DESIGN.read_text(), re.M)}


def cited(text: str) -> set[int]:
    out = {int(n) for n in re.findall(r"\b[Ee]rratum (\d+)", text)}
    for a, b in re.findall(r"\b[Ee]rrata (\d+)\s*[-–]\s*(\d+)", text):
        out.update(range(int(a), int(b) + 1))
    return out


def test_design_lists_its_items_in_order():
    items = sorted(design_items())
    assert items == list(range(1, len(items) + 1)) and len(items) >= 19


def test_the_citation_reader_finds_what_is_cited():
    assert cited("see erratum 9, and errata 1-2; Erratum 14") == {1, 2, 9, 14}
    assert cited("no citation here: erratum") == set()


@pytest.mark.parametrize("path", CITING, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_cited_erratum_is_in_docs_design(path):
    missing = cited(path.read_text()) - design_items()
    assert not missing, f"{path.relative_to(ROOT)} cites errata {sorted(missing)}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_point_at_files(page):
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
        if "://" in target or target.startswith("mailto:"):
            continue
        assert (page.parent / target).exists(), f"{page.name} links to missing {target}"


def test_every_module_the_architecture_names_exists():
    text = (ROOT / "docs" / "architecture.md").read_text()
    package = ROOT / "src" / "safehull"
    tree, moves = text.split("## Moved in the layout change")
    # the tree's and the flows' names are current; in the table of moves the new ones are
    for row in re.findall(r"^\| .* \| (.*) \|$", moves, re.M):
        for name in re.findall(r"`((?:[a-z_]+/)?[a-z_]+\.py)`", row):
            assert (package / name).exists() or (ROOT / name).exists(), name
    for name in sorted(set(re.findall(r"`((?:[a-z_]+/)?[a-z_]+\.py)`", tree))):
        assert (package / name).exists() or (ROOT / name).exists(), name
    # every source file appears in the tree drawing
    drawing = tree.split("```")[1]
    for path in sorted(package.rglob("*.py")):
        if path.name != "__init__.py":
            assert path.name in drawing, f"{path.relative_to(package)} is not in the tree"
