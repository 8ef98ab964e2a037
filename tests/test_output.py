"""Output read anywhere: piped, tables keep every number and id whole; `--json` on every command
that reports figures, with one syntax."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from ahtbench import cli
from ahtbench.commands import output

REPO = Path(__file__).resolve().parents[1]
BUNDLED_DB = REPO / "leaderboard" / "results.sqlite"
# Subcommands that report no figures: they download, export, copy or serve.
# commands that write files or serve, and report no figures
NO_FIGURES = {
    "data fetch",
    "data export-human",
    "store backup",
    "serve",
    "export onnx",
    "import jaxmarl",
    "layouts generate",
}


def _piped(*argv: str, tmp_path: Path) -> str:
    """stdout of `ahtbench ARGV` into a pipe, as in a log or CI; COLUMNS as narrow as a log's."""
    env = {**os.environ, "COLUMNS": "60"}
    result = subprocess.run(
        [sys.executable, "-m", "ahtbench", *argv],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    return result.stdout


def _ci(bounds: list[float], digits: int) -> str:
    return f"{bounds[0]:.{digits}f}–{bounds[1]:.{digits}f}"


def test_piped_evaluate_prints_every_ci_bound_whole(tmp_path):
    summary = tmp_path / "summary.json"
    out = _piped(
        *("evaluate", str(REPO / "agents/examples/random_agent.py"), "--layouts", "cramped_room"),
        *("--partners", "chef-slowed-*", "--episodes", "4", "--workers", "1"),
        *("--db", str(tmp_path / "r.sqlite"), "--json", str(summary)),
        tmp_path=tmp_path,
    )
    figures = json.loads(summary.read_text())
    groups = [figures["overall"], *figures["categories"].values()]
    expected = [
        text
        for g in groups
        for text in (
            _ci(g["mean_return_ci"], 1),
            _ci(g["normalized_ci"], 2),
            _ci(g["iqm_ci"], 2),
        )
    ]
    missing = [text for text in expected if text not in out]
    assert not missing and "…" not in out, f"cut or folded: {missing}\n{out}"


def test_piped_partners_audit_prints_every_partner_id_whole_on_its_row(tmp_path):
    audit = tmp_path / "audit.json"
    out = _piped(
        *("partners", "audit", "--db", str(BUNDLED_DB), "--layout", "cramped_room"),
        *("--json", str(audit)),
        tmp_path=tmp_path,
    )
    rows = json.loads(audit.read_text())["partners"]
    lines = out.splitlines()
    for row in rows:
        mine = [line for line in lines if f" {row['partner_id']} " in f" {line} "]
        assert len(mine) == 1, f"{row['partner_id']} is not whole on one line:\n{out}"
        assert f"{row['floor_return']:.1f}" in mine[0]
    assert len(rows) == 17 and "…" not in out


def test_console_off_a_terminal_is_as_wide_as_its_content():
    console = output.console()
    assert not console.is_terminal and console.width == output.UNBOUNDED_WIDTH


def _leaf_parsers() -> dict[str, argparse.ArgumentParser]:
    """Every command's parser, by its words ("partners audit"), from the CLI itself."""
    found: dict[str, argparse.ArgumentParser] = {}

    def walk(parser: argparse.ArgumentParser, words: tuple[str, ...]) -> None:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs:
            found[" ".join(words)] = parser
        for action in subs:
            for name, child in action.choices.items():
                walk(child, (*words, name))

    walk(cli.build_parser(), ())
    return found


@pytest.mark.parametrize("command", sorted(set(_leaf_parsers()) - NO_FIGURES))
def test_every_command_that_reports_figures_takes_json_path(command):
    json_option = [a for a in _leaf_parsers()[command]._actions if "--json" in a.option_strings]
    assert json_option and json_option[0].metavar == "PATH" and json_option[0].nargs is None


def test_json_dash_puts_the_json_alone_on_stdout(tmp_path):
    db = tmp_path / "results.sqlite"
    shutil.copyfile(BUNDLED_DB, db)
    out = _piped("store", "check", "--db", str(db), "--json", "-", tmp_path=tmp_path)
    report = json.loads(out)
    assert report["problems"] == [] and report["episodes"] > 0


def test_leaderboard_json_has_every_ranked_entry_with_its_ci(tmp_path, capsys):
    path = tmp_path / "board.json"
    argv = ["--db", str(BUNDLED_DB), "--layouts", "cramped_room", "--json", str(path)]
    assert cli.main(["leaderboard", *argv]) == 0
    shown = capsys.readouterr().out
    overall = [r for r in json.loads(path.read_text())["rows"] if r["group"] == "all"]
    assert {r["name"] for r in overall} >= {"SP", "BR(8)", "reference:floor", "random"}
    for r in overall:
        assert r["name"] in shown and r["normalized_lo"] <= r["normalized"] <= r["normalized_hi"]


def test_play_json_is_the_printed_score(tmp_path, capsys):
    path = tmp_path / "play.json"
    assert cli.main(["play", "--agents", "chef/cramped_room-v1,idle", "--json", str(path)]) == 0
    score = json.loads(path.read_text())
    assert f"scored {score['return']:g} ({score['soups']} soups)" in capsys.readouterr().out
