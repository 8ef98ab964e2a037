"""Rewrite the generated blocks that tests/test_leaderboard.py checks, from the bundled results.

    python -m tests.regenerate_blocks

After `ahtbench leaderboard --refresh`: each block between ``<!-- NAME:start -->`` and
``<!-- NAME:end -->`` on every page that holds it becomes the command output its test expects
(the ranking from `leaderboard.md`'s view, the paper and ordering tables from
`GENERATED_BLOCKS`), so that no number on a page is typed by hand.
"""

from __future__ import annotations

import re

from tests import doc_pages
from tests.test_leaderboard import BUNDLED, GENERATED_BLOCKS, _cli


def _ranking() -> str:
    from ahtbench import leaderboard as lb
    from ahtbench.leaderboard import formats as fmt

    board = lb.leaderboard(lb.load_results([BUNDLED / "results.sqlite"]))
    table = fmt.markdown_table(fmt.ranking_view(board)).split("\n", 2)[2]
    return table.strip().rsplit("\n\n", 1)[0]


def _command_output(marker: str) -> str:
    argv = ["--db", str(BUNDLED / "results.sqlite"), *GENERATED_BLOCKS[marker], "--format", "md"]
    code, out, err = _cli(argv)
    if code != 0:
        raise SystemExit(f"ahtbench leaderboard {' '.join(argv)} failed: {err.strip()}")
    return out.strip()


def rewrite(marker: str, text: str) -> list[str]:
    """Put `text` between `marker`'s markers on every page that has them; the pages changed."""
    escaped = re.escape(marker)
    pattern = re.compile(rf"(<!-- {escaped}:start -->\n)(.*?)(<!-- {escaped}:end -->)", re.S)
    changed = []
    for page in doc_pages.blocks(marker):
        old = page.read_text()
        new = pattern.sub(lambda m: m.group(1) + text + "\n" + m.group(3), old, count=1)
        if new != old:
            page.write_text(new)
            changed.append(f"{doc_pages.name(page)} ({marker})")
    return changed


def main() -> None:
    changed = rewrite("ranking-table", _ranking())
    for marker in GENERATED_BLOCKS:
        changed += rewrite(marker, _command_output(marker))
    print("\n".join(changed) if changed else "every generated block is current")


if __name__ == "__main__":
    main()
