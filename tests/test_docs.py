"""The user's documentation stands on its own: README and docs/ point only inside the repository.

A clone must be readable without the project's working folders next to it, so no page may refer
to ``shared/`` (tests and benchmarks may still read recorded data from there), and every relative
Markdown link must name a file of the repository; a link with ``#anchor`` into a Markdown page
must name one of that page's headings (GitHub's slug rule: lower case, punctuation dropped,
spaces to hyphens).
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("**/*.md"))]
LINK = re.compile(r"(?<!\!)\[[^\]]*\]\(([^)\s]+)\)|!\[[^\]]*\]\(([^)\s]+)\)")


def _slug(heading: str) -> str:
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    return {_slug(m.group(1)) for m in re.finditer(r"^#+\s+(.*)$", page.read_text(encoding="utf-8"), re.M)}


def _links(page: Path) -> list[str]:
    text = re.sub(r"```.*?```", "", page.read_text(encoding="utf-8"), flags=re.S)  # not inside code
    text = re.sub(r"`[^`\n]*`", "", text)
    return [a or b for a, b in LINK.findall(text)]


def test_the_pages_exist():
    assert (ROOT / "docs" / "vehicle.md").is_file() and len(PAGES) >= 4


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_page_refers_outside_the_repository(page):
    hits = [f"line {n}: {line.strip()}" for n, line in enumerate(page.read_text(encoding="utf-8").splitlines(), 1)
            if "shared/" in line or "SPEC.md" in line]
    assert not hits, f"{page.name} refers to files that are not in the repository:\n" + "\n".join(hits)


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(page):
    broken = []
    for target in _links(page):
        if re.match(r"[a-z]+:", target):  # http:, https:, mailto: - not files of the repository
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists() or ROOT not in dest.parents and dest != ROOT:
            broken.append(f"{target} (no such file in the repository)")
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            broken.append(f"{target} (no heading #{anchor} in {dest.name})")
    assert not broken, f"broken links in {page.name}: {broken}"


def test_the_link_checker_sees_broken_links(tmp_path):
    """The checker itself: a page with a good and two bad links yields exactly the bad ones."""
    page = tmp_path / "p.md"
    page.write_text("# A heading\n[ok](#a-heading) [bad](#nope) [gone](missing.md) `[x](y)`\n")
    assert _links(page) == ["#a-heading", "#nope", "missing.md"]
    assert "a-heading" in _anchors(page) and "nope" not in _anchors(page)
