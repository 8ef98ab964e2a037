"""The leaderboard page in a real browser: headless Chromium renders it from disk (screenshot)
and runs its sort script (DOM dump). Marked `browser`; skips where Chromium is not installed
(Debian: apt-get install chromium chromium-driver; `.ci/run` installs them)."""

from __future__ import annotations

import re
import shutil
import struct
import subprocess
import zlib
from pathlib import Path

import numpy as np
import pytest

from ahtbench import leaderboard as lb
from ahtbench.evaluate.references import FLOOR
from ahtbench.leaderboard import formats as fmt
from ahtbench.leaderboard import plots
from ahtbench.store import Store
from tests.test_leaderboard import _add

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(
        CHROMIUM is None,
        reason="headless Chromium is not installed (apt-get install chromium chromium-driver)",
    ),
]
FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)
WIDTH, HEIGHT = 1000, 900


@pytest.fixture(scope="module")
def page(tmp_path_factory) -> Path:
    """index.html of a small leaderboard whose names sort differently by rank and by name."""
    root = tmp_path_factory.mktemp("page")
    with Store(root / "results.sqlite") as s:
        _add(s, "reference:chef", "ahtbench.scripted:ScriptedChef", 160, reference=True)
        _add(s, FLOOR.name, FLOOR.factory, 10, reference=True)
        _add(s, "zeta", "/a/zeta.py", 150)
        _add(s, "SP", "/r/sp.py", 90)
        _add(s, "alpha", "/a/alpha.py", 30)
    results = lb.load_results([root / "results.sqlite"])
    board = lb.leaderboard(results)
    paper = lb.paper_table(results, entries_dir=root / "none")
    files = fmt.leaderboard_files(board, paper, {}, ["html"])
    fmt.write_outputs(files, root / "out")
    return root / "out" / "index.html"


def _chromium(profile: Path, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [CHROMIUM, *FLAGS, f"--user-data-dir={profile}", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _decode_png(data: bytes) -> np.ndarray:
    """(H, W, C) uint8 pixels of an 8-bit RGB or RGBA PNG (what Chromium writes)."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, header = 8, b"", None
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind, body = data[pos + 4 : pos + 8], data[pos + 8 : pos + 8 + length]
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        pos += 12 + length
    width, height, depth, colour_type = header[:4]
    assert depth == 8 and colour_type in (2, 6), header
    bpp = 3 if colour_type == 2 else 4
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(height, 1 + width * bpp)
    out = np.zeros((height, width * bpp), np.uint8)
    prev = np.zeros(width * bpp, np.int64)
    for y in range(height):
        kind, line = raw[y, 0], raw[y, 1:].astype(np.int64)
        if kind == 0:
            cur = line
        elif kind == 1:
            cur = np.cumsum(line.reshape(width, bpp), axis=0).reshape(-1) % 256
        elif kind == 2:
            cur = (line + prev) % 256
        else:  # average and Paeth depend on the decoded left neighbour: byte by byte
            cur_list, up = [0] * len(line), prev.tolist()
            for i, v in enumerate(line.tolist()):
                a = cur_list[i - bpp] if i >= bpp else 0
                b = up[i]
                if kind == 3:
                    cur_list[i] = (v + (a + b) // 2) % 256
                else:
                    c = up[i - bpp] if i >= bpp else 0
                    p = a + b - c
                    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                    pred = a if pa <= pb and pa <= pc else b if pb <= pc else c
                    cur_list[i] = (v + pred) % 256
            cur = np.array(cur_list, np.int64)
        out[y], prev = cur, cur
    return out.reshape(height, width, bpp)


@pytest.fixture(scope="module")
def screenshot(page, tmp_path_factory) -> np.ndarray:
    root = tmp_path_factory.mktemp("shot")
    png = root / "page.png"
    result = _chromium(
        root / "profile", f"--window-size={WIDTH},{HEIGHT}", f"--screenshot={png}", page.as_uri()
    )
    assert png.is_file(), result.stderr[-2000:]
    return _decode_png(png.read_bytes())


def test_screenshot_has_the_window_size(screenshot):
    assert screenshot.shape[:2] == (HEIGHT, WIDTH)


def test_screenshot_is_not_blank(screenshot):
    rgb = screenshot[..., :3].astype(np.int32)
    colours = np.unique((rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2])
    assert len(colours) > 50


def test_screenshot_shows_the_bar_chart(screenshot):
    # The first entry's bars are drawn in the first palette colour: the inline SVG rendered.
    rgb = tuple(int(plots.colour(0)[i : i + 2], 16) for i in (1, 3, 5))
    assert (screenshot[..., :3] == rgb).all(axis=-1).sum() > 100


def _dom(page: Path, profile: Path, fragment: str = "") -> str:
    result = _chromium(profile, "--dump-dom", page.as_uri() + fragment)
    assert result.returncode == 0 and "</html>" in result.stdout, result.stderr[-2000:]
    return result.stdout


def _names_in_order(dom: str) -> list[str]:
    table = re.search(r'<table id="ranking".*?</table>', dom, re.S).group(0)
    rows = re.findall(r"<tr[^>]*>(.*?)</tr>", table.split("<tbody>")[1], re.S)
    return [re.findall(r"<td[^>]*>(.*?)</td>", r, re.S)[1] for r in rows]


def test_sort_script_marks_every_table(page, tmp_path):
    dom = _dom(page, tmp_path / "profile")
    tables = re.findall(r"<table [^>]*>", dom)
    assert len(tables) == 2 and all('data-sortable="ready"' in t for t in tables)


def test_rows_start_in_rank_order(page, tmp_path):
    assert _names_in_order(_dom(page, tmp_path / "profile")) == ["zeta", "SP", "alpha", FLOOR.name]


def test_sort_script_sorts_by_a_column(page, tmp_path):
    dom = _dom(page, tmp_path / "profile", "#sort=ranking:1:asc")
    assert _names_in_order(dom) == ["alpha", "reference:floor", "SP", "zeta"]
    assert re.search(r'<th scope="col" aria-sort="ascending">entry</th>', dom)
