"""`ahtbench play` with a user's own agent: a .py file or a checkpoint, in either seat, run in the
evaluator's sandbox."""

from __future__ import annotations

from ahtbench.cli import main

CHECKPOINT = "agents/examples/checkpoints/cramped_room.pt"


def test_play_takes_an_agent_file_in_seat_0(capsys):
    assert main(["play", "--agents", "agents/examples/random_agent.py,idle"]) == 0
    assert "random_agent.py + idle scored" in " ".join(capsys.readouterr().out.split())


def test_play_takes_a_checkpoint_in_seat_1(capsys):
    assert main(["play", "--agents", f"chef/cramped_room-v1,{CHECKPOINT}"]) == 0
    assert f"+ {CHECKPOINT} scored" in " ".join(capsys.readouterr().out.split())


def test_play_reports_a_crashing_agent_in_one_line(tmp_path, capsys):
    agent = tmp_path / "crash.py"
    agent.write_text("def make_agent(layout):\n    raise RuntimeError('no agent today')\n")
    assert main(["play", "--agents", f"idle,{agent}"]) == 2
    assert "no agent today" in capsys.readouterr().err


def test_play_refuses_a_partner_of_another_layout_in_one_line(tmp_path, capsys):
    grid = tmp_path / "tall.layout"
    grid.write_text("XXPXX\nO1 2O\nX   X\nX   X\nXDXSX\n")
    assert main(["play", "--layout", str(grid), "--agents", "chef/cramped_room-v1,idle"]) == 2
    err = capsys.readouterr().err
    assert "unknown partner 'chef/cramped_room-v1' on kitchen tall_" in err
    assert "use chef/tall_" in err and len(err.strip().splitlines()) == 1
    argv = ["play", "--layout", "coordination_ring", "--agents", "idle,chef/cramped_room-v1"]
    assert main(argv) == 2
    assert "use chef/coordination_ring-v1" in capsys.readouterr().err


def test_play_passes_the_agent_seed_to_agent_files_only(tmp_path, capsys):
    agent = tmp_path / "seeded.py"
    agent.write_text(
        "from ahtbench.agent import IdleAgent\n"
        "def make_agent(layout, seed=0):\n"
        "    assert seed == 3, f'got seed {seed}'\n"
        "    return IdleAgent()\n"
    )
    argv = ["play", "--agents", f"{agent},{CHECKPOINT}", "--agent-seed", "3"]
    assert main(argv) == 0, capsys.readouterr().err  # the checkpoint takes no seed: none given
    assert main(["play", "--agents", f"{agent},idle"]) == 2
    assert "got seed 0" in capsys.readouterr().err
