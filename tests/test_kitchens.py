"""Kitchens beyond the classic five: playability checks, the solo delivery, random generation."""

from dataclasses import replace

import numpy as np
import pytest

from ahtbench.cli import main
from ahtbench.evaluate.floor import AlwaysStay
from ahtbench.kitchens import check, generate, require_playable
from ahtbench.overcooked import engine
from ahtbench.overcooked.engine import Action, Direction
from ahtbench.overcooked.layouts import LAYOUTS, LayoutError, parse_grid
from ahtbench.overcooked.observe import observe
from ahtbench.scripted import ScriptedChef

# Five kinds of unplayable grid, each with the words its one line must contain.
UNPLAYABLE = {
    "walled_in_start": ("XXPXX\nO1X2O\nXXX X\nXDXSX\n", "dish pile"),
    "start_inside_counters": ("XXXXXXX\nX1XO PX\nXXX 2 X\nXDS   X\nXXXXXXX\n", "walled in"),
    "no_reachable_pot": ("XXXXX\nO1 2O\nX   X\nXDXSX\nXXPXX\n", "pot"),
    "sealed_halves": (
        "XXXXXXXX\nO1XXX2PX\nP XXX  X\nD XXXO X\nXSXXXXSX\n",
        "no counter lets it pass",
    ),
    "no_serving_spot": ("XXPXX\nO1 2O\nX   X\nXDXXX\n", "serving spot"),
    # playable but for its width: the chef's tables would be 25 x 25 x 4 cells cubed
    "too_wide": (
        "XXP" + "X" * 22 + "\nO1 2" + " " * 20 + "X\nX" + " " * 23 + "X\nXDXS" + "X" * 21 + "\n",
        "at most 24 x 24",
    ),
}


def _chef_delivers(layout, chef_seat: int, steps: int, games: int = 2, seed: int = 0) -> bool:
    """Whether the chef with the floor agent (always stays) delivers in every game within
    `steps` steps (shorter than an episode, so the check stays cheap)."""
    agents = [ScriptedChef(layout), AlwaysStay()]
    if chef_seat == 1:
        agents.reverse()
    state = engine.reset(layout, games, seed)
    for i, agent in enumerate(agents):
        agent.reset(games, seed + i)
    delivered = np.zeros(games)
    for _ in range(steps):
        obs = observe(state)
        joint = np.stack([agents[0].act(obs[0]), agents[1].act(obs[1])], axis=1)
        state, reward, _, _ = engine.step(state, joint)
        delivered += reward
    return bool((delivered > 0).all())


@pytest.mark.parametrize("name", LAYOUTS)
def test_classic_layouts_are_playable(name):
    assert check(LAYOUTS[name]).playable


def test_forced_coordination_forces_passing():
    report = check(LAYOUTS["forced_coordination"])
    assert not report.solo and report.handover_counters > 0


def test_cramped_room_solo_delivery_is_the_engine_played_plan():
    # cook 2 starts facing its onion pile: 14 steps for three onions, 6 for a plate and back to
    # the pot, waiting for the soup until step 34, then 3 steps to serve: 37.
    up, down, right, left, stay, act = (
        Action.UP,
        Action.DOWN,
        Action.RIGHT,
        Action.LEFT,
        Action.STAY,
        Action.INTERACT,
    )
    onion = [right, act, left, up, act]
    plan = [act, left, up, act, *onion, *onion, down, left, down, act, right, up]
    plan += [stay] * 13 + [act, right, down, act]
    layout = LAYOUTS["cramped_room"]
    state = engine.reset(layout, 1, 0)
    state = replace(state, facing=np.array([[Direction.UP, Direction.RIGHT]]))
    delivered_at = None
    for t, a in enumerate(plan, 1):
        state, reward, _, _ = engine.step(state, np.array([[stay, a]]))
        if reward[0] > 0:
            delivered_at = t
    assert delivered_at == len(plan) == 37
    assert check(layout).solo_steps[1] == 37


@pytest.mark.parametrize("kind", UNPLAYABLE)
def test_unplayable_grid_is_refused_with_its_problem(kind):
    grid, words = UNPLAYABLE[kind]
    with pytest.raises(LayoutError, match=words):  # a KitchenError, or the parser's own
        require_playable(parse_grid(grid, kind))


@pytest.mark.parametrize("kind", UNPLAYABLE)
def test_layouts_check_refuses_an_unplayable_grid_in_one_line(kind, tmp_path, capsys):
    path = tmp_path / f"{kind}.txt"
    path.write_text(UNPLAYABLE[kind][0])
    assert main(["layouts", "check", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and UNPLAYABLE[kind][1] in err


def test_generation_is_deterministic_per_seed():
    assert generate(7, 6, 8).rows == generate(7, 6, 8).rows
    assert generate(7, 6, 8).rows != generate(8, 6, 8).rows


def test_generated_kitchen_has_the_requested_size():
    layout = generate(3, 9, 11)
    assert (layout.height, layout.width) == (9, 11)


def test_two_hundred_generated_kitchens_pass_check():
    for seed in range(200):
        report = check(generate(seed, 5, 7))
        assert report.playable, (seed, report.problem)


def test_chef_delivers_on_generated_kitchens_with_a_solo_delivery():
    solo, misses = 0, set()
    for seed in range(200):
        layout = generate(seed, 5, 7)
        report = check(layout)
        if not report.solo:
            continue
        solo += 1
        # the chef with the floor agent, in a seat whose check found a solo delivery, within
        # three times its length; seats are tried from the shortest solo delivery
        seats = sorted((s, seat) for seat, s in enumerate(report.solo_steps) if s is not None)
        if not any(_chef_delivers(layout, seat, 3 * steps) for steps, seat in seats):
            misses.add(seed)
    assert solo > 100  # most draws leave one floor; the test must see many solo kitchens
    assert misses == set()


def test_generator_also_draws_kitchens_that_force_passing():
    assert any(not check(generate(seed, 5, 7)).solo for seed in range(200))


def test_chef_with_the_floor_agent_delivers_on_a_solo_kitchen():
    layout = next(g for g in (generate(s, 5, 7) for s in range(50)) if check(g).solo)
    assert _chef_delivers(layout, check(layout).solo_steps.index(check(layout).shortest_solo), 400)


def test_layouts_generate_writes_a_kitchen_that_check_accepts(tmp_path, capsys):
    out = tmp_path / "mine.txt"
    assert main(["layouts", "generate", "--seed", "5", "--size", "6x8", "--out", str(out)]) == 0
    assert out.read_text().count("\n") == 6
    assert main(["layouts", "check", str(out)]) == 0
    assert "playable" in capsys.readouterr().out


@pytest.mark.parametrize("size", ["5", "3x7", "5x99", "axb"])
def test_layouts_generate_refuses_a_bad_size(size, capsys):
    assert main(["layouts", "generate", "--seed", "0", "--size", size]) == 2
    assert "--size" in capsys.readouterr().err


def test_docs_check_example_is_what_check_prints():
    from pathlib import Path

    page = (Path(__file__).parent.parent / "docs" / "kitchens.md").read_text()
    blocks = [b for b in page.split("\n\n") if b.startswith("    ")]
    grid = "\n".join(line[4:] for line in blocks[0].splitlines())
    printed = blocks[1].splitlines()[1].strip()
    assert check(parse_grid(grid, "my_kitchen")).summary() == printed


def test_layouts_check_reads_an_overcooked_ai_layout_file(tmp_path, capsys):
    rows = generate(2, 5, 7).rows
    grid = "\n                ".join(rows)  # overcooked_ai indents every row but the first
    path = tmp_path / "theirs.layout"
    path.write_text(f'{{\n    "grid":  """{grid}""",\n    "start_bonus_orders": [],\n}}\n')
    assert main(["layouts", "check", str(path)]) == 0
    assert "theirs (5x7): playable" in capsys.readouterr().out
