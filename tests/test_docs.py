"""The README is a front door: short, and it links every page of the user guide in docs/."""
from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
README = REPO / "README.md"
MAX_README_LINES = 260


def readme_links() -> set[Path]:
    """The files the README's markdown links point to, resolved."""
    text = README.read_text(encoding="utf-8")
    return {(REPO / target).resolve() for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text)
            if not re.match(r"[a-z]+:", target)}


def test_the_readme_stays_a_front_door():
    lines = README.read_text(encoding="utf-8").count("\n")
    assert lines < MAX_README_LINES, f"README.md has {lines} lines: move the detail into a page of docs/"


def test_the_readme_links_every_page_of_the_guide():
    pages = {p.resolve() for p in (REPO / "docs").glob("*.md")}
    assert len(pages) >= 13  # the guide's pages: the check below has something to find
    unlinked = sorted(p.name for p in pages - readme_links())
    assert not unlinked, f"README.md does not link these pages of docs/: {unlinked}"


def test_the_readme_links_the_index_of_the_measurements():
    assert (REPO / "docs" / "results" / "README.md").resolve() in readme_links()
    measured = {p.name for p in (REPO / "docs" / "results").glob("2*.md")}
    index = (REPO / "docs" / "results" / "README.md").read_text(encoding="utf-8")
    assert measured and all(f"]({name})" in index for name in measured)


def test_the_plugin_guide_shows_the_tested_example():
    example = (REPO / "examples" / "heads_only_plugin" / "fewshotgait_heads.py").read_text(encoding="utf-8").strip()
    assert example in (REPO / "docs" / "WRITING_A_METHOD.md").read_text(encoding="utf-8")


def test_the_development_guide_lists_exactly_the_enforced_levels():
    """docs/DEVELOPMENT.md's layout table is tests/test_architecture.py's LEVELS, rung for rung."""
    import re

    from test_architecture import LEVELS

    text = (REPO / "docs" / "DEVELOPMENT.md").read_text(encoding="utf-8")
    table = text[text.index("## Layout of the package"):text.index("## The test suite and CI")]
    rows = [line for line in table.splitlines() if re.match(r"\| \d+ \|", line)]
    documented = []
    for row in rows:
        places = row.split("|")[2]
        documented.append(tuple(("" if p.strip() == "the package" else p.strip().strip("`"))
                                for p in places.split(",")))
    assert [int(row.split("|")[1]) for row in rows] == list(range(len(LEVELS)))
    assert [tuple(sorted(p)) for p in documented] == [tuple(sorted(p)) for p in LEVELS]
