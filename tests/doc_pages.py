"""The README and the docs/ pages, and the generated blocks that tests keep in sync with them.

A generated block is the text between ``<!-- NAME:start -->`` and ``<!-- NAME:end -->``; it lives
on the page of its topic (a block may appear on more than one page, each copy is checked).
"""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"


def pages() -> list[Path]:
    """README.md, then every Markdown page under docs/."""
    return [REPO / "README.md", *sorted(DOCS.rglob("*.md"))]


def blocks(marker: str) -> dict[Path, str]:
    """Every page holding the block ``marker`` -> the block's text (without the markers)."""
    escaped = re.escape(marker)
    pattern = re.compile(rf"<!-- {escaped}:start -->\n(.*?)<!-- {escaped}:end -->", re.S)
    found = {}
    for page in pages():
        match = pattern.search(page.read_text())
        if match:
            found[page] = match.group(1)
    return found


def name(page: Path) -> str:
    """The page's path relative to the repository, for messages."""
    return str(page.relative_to(REPO))
