"""The README and docs/: links that resolve, a README that stays short, a site that builds."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests import doc_pages

# [text](target) and ![alt](target), outside code; a target may carry a "title".
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FENCE = re.compile(r"^(```|~~~).*?^\1", re.S | re.M)
INLINE_CODE = re.compile(r"`[^`\n]*`")
HEADING = re.compile(r"^#{1,6}\s+(.*?)\s*#*\s*$", re.M)


def _prose(text: str) -> str:
    """The page without code blocks, inline code and HTML comments (links there are not links)."""
    text = FENCE.sub("", text)
    text = re.sub(r"<!--.*?-->", "", text, flags=re.S)
    return INLINE_CODE.sub("", text)


def _anchors(page: Path) -> set[str]:
    """The heading anchors of a page, as GitHub and as mkdocs (Python-Markdown's toc) spell them."""
    anchors = set()
    for title in HEADING.findall(FENCE.sub("", page.read_text())):
        plain = re.sub(r"[^\w\s-]", "", title.replace("`", "")).strip().lower()
        anchors.add(re.sub(r"\s", "-", plain))  # GitHub: one hyphen per space
        anchors.add(re.sub(r"[-\s]+", "-", plain))  # mkdocs: runs collapse
    return anchors


def _relative_links(page: Path) -> list[str]:
    return [t for t in LINK.findall(_prose(page.read_text())) if not re.match(r"[a-z]+:", t)]


@pytest.mark.parametrize("page", doc_pages.pages(), ids=doc_pages.name)
def test_every_relative_link_reaches_a_file_and_its_heading(page):
    broken = []
    for target in _relative_links(page):
        path, _, anchor = target.partition("#")
        resolved = (page.parent / path).resolve() if path else page
        if not resolved.exists():
            broken.append(f"{target} (no file {resolved.relative_to(doc_pages.REPO)})")
        elif anchor and resolved.suffix == ".md" and anchor not in _anchors(resolved):
            broken.append(f"{target} (no heading #{anchor})")
    assert not broken, f"{doc_pages.name(page)} has broken links: {', '.join(broken)}"


def test_the_link_check_finds_a_broken_link(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("# Title\n\n[ok](#title) [gone](missing.md) `[code](not-a-link.md)`\n")
    assert _relative_links(page) == ["#title", "missing.md"]
    assert "title" in _anchors(page)


def test_readme_stays_the_front_door():
    lines = (doc_pages.REPO / "README.md").read_text().count("\n")
    assert lines <= 300, f"README.md has {lines} lines; move a topic's text to its page in docs/"


def test_docs_site_builds_strictly(tmp_path):
    if importlib.util.find_spec("mkdocs") is None or importlib.util.find_spec("material") is None:
        pytest.skip("mkdocs and mkdocs-material are not installed (pip install -e '.[dev]')")
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=doc_pages.REPO,
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr[-4000:]
    assert (tmp_path / "site" / "index.html").exists()
