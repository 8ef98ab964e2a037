"""docs/bring-your-agent.md: every command on the page runs, in order, in a fresh folder.

The page's Python blocks that start with ``# file: NAME`` are written there first; its
``bash`` blocks are run line by line (``ahtbench`` and ``python`` are this interpreter's). The
JaxMARL params file the page saves with flax is the checked-in fixture.
"""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.fixtures.jaxmarl_params import FIXTURE

pytest.importorskip("onnxruntime", reason="the page's ONNX commands need the onnx extra")
pytest.importorskip("msgpack", reason="the page's JaxMARL command needs the jaxmarl extra")

REPO = Path(__file__).resolve().parents[1]
PAGE = REPO / "docs" / "bring-your-agent.md"
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)
FILE_MARK = "# file: "
PATHS = ("From JaxMARL", "From PyTorch", "From ONNX", "From a plain Python class")


def _blocks(language: str) -> list[str]:
    return [body for lang, body in FENCE.findall(PAGE.read_text()) if lang == language]


def _commands() -> list[str]:
    return [
        line.strip()
        for body in _blocks("bash")
        for line in body.splitlines()
        if line.strip() and not line.lstrip().startswith("#")
    ]


def _argv(command: str) -> list[str]:
    words = shlex.split(command)
    if words[0] == "ahtbench":
        return [sys.executable, "-m", "ahtbench", *words[1:]]
    if words[0] == "python":
        return [sys.executable, *words[1:]]
    raise AssertionError(f"the page runs {words[0]!r}; the test knows ahtbench and python")


@pytest.fixture
def folder(tmp_path):
    root = tmp_path
    for body in _blocks("python"):
        if body.startswith(FILE_MARK):
            name = body.splitlines()[0].removeprefix(FILE_MARK).strip()
            (root / name).write_text(body)
    shutil.copy(FIXTURE, root / "ippo_ff_cramped_room.msgpack")
    (root / "agents").symlink_to(REPO / "agents")
    return root


def test_every_path_of_the_page_has_a_command():
    text = PAGE.read_text()
    for title in PATHS:
        section = text.split(f"## {title}\n", 1)[1].split("\n## ", 1)[0]
        assert "```bash\n" in section, title


def test_the_page_writes_its_agent_files():
    names = [b.splitlines()[0] for b in _blocks("python") if b.startswith(FILE_MARK)]
    assert len(names) == 3, names


def test_the_page_commands_run_in_order(folder):
    """One test: a command may use what an earlier one wrote (import, then evaluate)."""
    commands = _commands()
    assert len(commands) >= 7, commands
    for command in commands:
        result = subprocess.run(
            _argv(command), cwd=folder, capture_output=True, text=True, timeout=600
        )
        out = f"{result.stdout[-2000:]}\n{result.stderr[-2000:]}"
        assert result.returncode == 0, f"{command}\n{out}"


def test_the_error_the_page_quotes_is_the_one_ahtbench_gives(tmp_path):
    quoted = re.search(r"`(layer Dense_0 takes .*?)`", PAGE.read_text(), re.S).group(1)
    quoted = " ".join(quoted.split())
    params = ["import", "jaxmarl", str(FIXTURE), "--layout", "counter_circuit"]
    result = subprocess.run(
        [sys.executable, "-m", "ahtbench", *params, "--out", str(tmp_path / "x.pt")],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2
    assert quoted in " ".join(result.stderr.split())
