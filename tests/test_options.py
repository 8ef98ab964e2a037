"""One list syntax: every command's --layouts, --entries and --categories take `a b`, `a,b` or a
mix, and mean the same list."""

from __future__ import annotations

import argparse

import pytest

from ahtbench import cli
from ahtbench.commands.options import add_list_option, parse_layouts, split_list
from ahtbench.overcooked.layouts import LAYOUTS

TWO_LAYOUTS = ["cramped_room", "forced_coordination"]
# (argv before the list option, the option, the two values, the attribute)
COMMANDS = [
    (["evaluate", "agent.py"], "--layouts", TWO_LAYOUTS, "layouts"),
    (["leaderboard"], "--layouts", TWO_LAYOUTS, "layouts"),
    (["leaderboard"], "--categories", ["human-proxy", "slowed"], "categories"),
    (["train-reference"], "--layouts", TWO_LAYOUTS, "layouts"),
    (["train-reference"], "--entries", ["sp", "br8"], "entries"),
    (["report-bc"], "--layouts", TWO_LAYOUTS, "layouts"),
    (["train-partners", "bc"], "--layouts", TWO_LAYOUTS, "layouts"),
    (["serve"], "--layouts", TWO_LAYOUTS, "layouts"),
]


def _parse(argv):
    return cli.build_parser().parse_args(argv)


@pytest.mark.parametrize(("head", "flag", "values", "dest"), COMMANDS)
@pytest.mark.parametrize("syntax", ["spaces", "commas", "mixed"])
def test_list_options_take_spaces_commas_or_both(head, flag, values, dest, syntax):
    words = {
        "spaces": values,
        "commas": [",".join(values)],
        "mixed": [f"{values[0]},", values[1]],
    }[syntax]
    assert getattr(_parse([*head, flag, *words]), dest) == values


def test_split_list_drops_blanks_and_strips():
    assert split_list(["a, b", "", "c,"]) == ["a", "b", "c"] and split_list("x") == ["x"]


def test_an_empty_list_is_refused(capsys):
    parser = argparse.ArgumentParser(prog="p")
    add_list_option(parser, "--things", metavar="T", help="things")
    with pytest.raises(SystemExit):
        parser.parse_args(["--things", ","])
    assert "--things needs at least one value" in capsys.readouterr().err


def test_the_defaults_are_lists():
    assert _parse(["train-reference"]).layouts == ["cramped_room"]
    assert _parse(["report-bc"]).layouts == list(LAYOUTS)


def test_layout_lists_of_either_syntax_resolve_alike():
    assert parse_layouts(["cramped_room,coord_ring"]) == parse_layouts("cramped_room,coord_ring")
    assert parse_layouts(["cramped_room", "coord_ring"]) == ["cramped_room", "coordination_ring"]


def test_the_leaderboard_takes_comma_separated_layouts(tmp_path):
    from ahtbench.store import Store
    from tests.test_leaderboard import _add, _cli

    with Store(tmp_path / "r.sqlite") as s:
        _add(s, "reference:chef", "ahtbench.scripted:ScriptedChef", 160, reference=True)
        _add(s, "SP", "/repo/agents/reference/sp.py", 90)
    argv = ["--db", str(tmp_path / "r.sqlite"), "--format", "csv"]
    spaces = _cli([*argv, "--layouts", "cramped_room", "coordination_ring"])
    commas = _cli([*argv, "--layouts", "cramped_room,coordination_ring"])
    assert spaces[0] == commas[0] == 0 and spaces[1] == commas[1]


@pytest.mark.parametrize("command", [["evaluate", "agent.py"], ["leaderboard"]])
def test_ci_takes_partners_or_episodes(command, capsys):
    assert _parse(command).ci == "partners"
    assert _parse([*command, "--ci", "episodes"]).ci == "episodes"
    with pytest.raises(SystemExit):
        _parse([*command, "--ci", "tasks"])
    assert "invalid choice: 'tasks'" in capsys.readouterr().err
