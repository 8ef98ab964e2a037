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
