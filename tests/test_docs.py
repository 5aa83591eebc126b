"""The README and docs/ pages point at things that exist: linked pages, cited files, benches."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")
CITED = re.compile(r"`((?:mission|sim|links|bench|tests)/[\w./{},-]+)`")
BENCH = re.compile(r"\bbench/\w+\.py")


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_links_and_cited_paths_exist(page: Path) -> None:
    text = page.read_text(encoding="utf-8")
    for target in LINK.findall(text):
        if target.startswith(("http://", "https://", "mailto:")):
            continue
        assert (page.parent / target).exists(), f"{page.name}: link to missing {target}"
    for bench in BENCH.findall(text):
        assert (REPO / bench).is_file(), f"{page.name}: names missing {bench}"
    for cited in CITED.findall(text):
        path = cited.rstrip(".,")
        if "{" in path:  # `mission/commands/{train,evaluate}.py`
            stem, _, rest = path.partition("{")
            names, _, tail = rest.partition("}")
            paths = [stem + n + tail for n in names.split(",")]
        else:
            paths = [path]
        for p in paths:
            assert (REPO / p).exists(), f"{page.name}: cites missing {p}"


def test_every_page_is_linked_from_the_index_and_the_readme_links_the_index() -> None:
    index = (REPO / "docs" / "index.md").read_text(encoding="utf-8")
    for page in PAGES[1:]:
        if page.name != "index.md":
            assert f"]({page.name})" in index, f"docs/index.md does not link {page.name}"
    assert "](docs/index.md)" in (REPO / "README.md").read_text(encoding="utf-8")
