import json

import pytest

from ahtbench.cli import main


def test_play_prints_the_score(capsys):
    assert main(["play", "--layout", "cramped_room", "--agents", "random,idle"]) == 0
    assert "scored" in capsys.readouterr().out


def test_play_render_draws_frames_and_the_score(capsys):
    assert main(["play", "--agents", "idle,idle", "--render"]) == 0
    out = capsys.readouterr().out
    assert "step 400" in out and "scored 0" in out


def test_play_with_unknown_layout_exits_2_with_one_line(capsys):
    assert main(["play", "--layout", "nowhere"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: unknown layout 'nowhere'") and "\n" not in err


def test_play_with_one_agent_exits_2(capsys):
    assert main(["play", "--agents", "random"]) == 2
    assert "two players" in capsys.readouterr().err


def test_play_accepts_a_layout_file(tmp_path, capsys):
    grid = tmp_path / "big.txt"
    grid.write_text("XXXPXXXX\nO 1    X\nX  XX  S\nD    2 X\nXXXXPXXX\n")
    assert main(["play", "--layout", str(grid)]) == 0
    assert capsys.readouterr().out.startswith("big_")  # registered, as evaluate names it


def test_bench_env_writes_json(tmp_path):
    path = tmp_path / "bench.json"
    assert main(["bench", "env", "--batch", "16", "--steps", "50", "--json", str(path)]) == 0
    result = json.loads(path.read_text())
    assert (
        result["batch"] == 16
        and result["layout"] == "cramped_room"
        and result["env_steps_per_s"] > 0
    )


def test_help_lists_subcommands(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert "play" in out and "bench" in out


def test_train_reference_with_an_unplayable_grid_exits_2_with_one_line(capsys, tmp_path):
    # a grid file is trained on (docs/kitchens.md) once it is playable; this one has no
    # reachable dish pile
    grid = tmp_path / "mini.layout"
    grid.write_text("XXPXX\nO1  O\nX  2X\nXXXSX\nXXDXX\n")
    assert main(["train-reference", "--layouts", str(grid), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "dish pile" in err


def test_building_the_parser_imports_no_torch():
    # every command, --help included, would otherwise wait about 1.5 s for torch to load
    import subprocess
    import sys

    code = "import sys, ahtbench.cli as c; c.build_parser(); print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_the_parsers_activation_names_are_the_networks():
    from ahtbench.commands.import_agent import ACTIVATION_NAMES
    from ahtbench.nets import ACTIVATIONS

    assert ACTIVATION_NAMES == tuple(sorted(ACTIVATIONS))


def test_evaluate_still_takes_the_old_name_of_its_memory_limit():
    from ahtbench.cli import build_parser
    from ahtbench.commands.evaluate import config_from_args

    def memory(*argv):
        return config_from_args(build_parser().parse_args(["evaluate", "a.py", *argv])).limits

    assert memory().memory_mb == 4096
    assert memory("--memory-mb", "100").memory_mb == memory("--memory-limit", "100").memory_mb
    assert memory("--memory-mb", "100").memory_mb == 100
