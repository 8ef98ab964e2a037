"""Custom kitchens end to end: their partner set, evaluating on them, refusing unplayable ones."""

import json
import shutil

import pytest

from ahtbench import native, partners
from ahtbench.cli import main
from ahtbench.evaluate.partner_set import PartnerSet
from ahtbench.kitchens import check, generate
from ahtbench.kitchens import partner_set as kitchen_partners
from ahtbench.kitchens import registry as kitchens
from ahtbench.leaderboard.results import BUNDLED_DB
from ahtbench.partners import Category
from tests.test_evaluate import EXAMPLES
from tests.test_kitchens import UNPLAYABLE

RANDOM_AGENT = str(EXAMPLES / "random_agent.py")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A fresh ahtbench cache for the kitchens and their partners, with the compiled C paths of
    the real one copied in (so nothing is rebuilt)."""
    real = native.cache_dir()
    fresh = tmp_path / "cache"
    fresh.mkdir()
    for library in real.glob("*.so"):
        shutil.copy(library, fresh / library.name)
    monkeypatch.setenv("AHTBENCH_CACHE", str(fresh))
    return fresh


@pytest.fixture
def grid_file(tmp_path):
    """A generated kitchen where one cook can deliver alone, as a grid file."""
    layout = next(g for g in (generate(s, 5, 7) for s in range(50)) if check(g).solo)
    path = tmp_path / "my_kitchen.txt"
    path.write_text(layout.grid + "\n")
    return path


def test_kitchen_name_carries_the_stem_and_content_hash(cache, grid_file):
    layout = kitchens.resolve(str(grid_file))
    assert layout.name.startswith("my_kitchen_") and len(layout.name) == len("my_kitchen_") + 8
    assert kitchens.resolve(layout.name) == layout  # registered: resolved by name anywhere


def test_kitchen_set_has_the_classic_held_out_scripted_families_and_floors(cache, grid_file):
    kitchen = kitchens.resolve(str(grid_file)).name
    chosen = PartnerSet(kitchen_partners.registry_name(kitchen, None))
    families = {s.family for s in chosen.specs.values()}
    classic = {
        s.family
        for s in partners.select("cramped_room", "held-out")
        if s.category not in (Category.HUMAN_PROXY, Category.SELF_PLAY)
    }
    assert families == classic
    assert all(s.held_out and s.layout == kitchen for s in chosen.specs.values())


def test_kitchen_set_version_is_per_layout_hash(cache, tmp_path):
    versions = set()
    for seed in (1, 2):
        path = tmp_path / f"k{seed}.txt"
        path.write_text(generate(seed, 5, 7).grid)
        kitchen = kitchens.resolve(str(path)).name
        version = PartnerSet(kitchen_partners.registry_name(kitchen, None)).version
        assert version.startswith("kitchen-1+")
        versions.add(version)
    assert len(versions) == 2


def test_classic_partner_set_version_is_unchanged():
    assert PartnerSet().version.startswith("3+")


def _evaluate(grid_file, db, *extra):
    return main(
        [
            "evaluate",
            RANDOM_AGENT,
            "--layouts",
            str(grid_file),
            "--partner-budget",
            "smoke",
            "--partners",
            "sp-*",
            "--episodes",
            "2",
            "--isolation",
            "none",
            "--workers",
            "1",
            "--db",
            str(db),
            "--json",
            str(db.with_suffix(".json")),
            *extra,
        ]
    )


def test_evaluate_on_a_new_kitchen_trains_its_partners_once(
    cache, grid_file, tmp_path, capsys, monkeypatch
):
    assert _evaluate(grid_file, tmp_path / "first.sqlite") == 0
    out, err = capsys.readouterr()
    assert "training its 2 held-out self-play partners at the smoke budget" in err
    assert "mean return" in out and "scores over partners" in out
    assert "no human-proxy partner on my_kitchen_" in out
    first = json.loads((tmp_path / "first.json").read_text())
    assert {t["partner_id"].split("/")[0] for t in first["tasks"]} >= {"sp-s1000-smoke"}

    _check_boards(grid_file, tmp_path / "first.sqlite", capsys)

    def no_training(*args, **kwargs):
        raise AssertionError("the second evaluation trained")

    monkeypatch.setattr(kitchen_partners, "train_self_play_partners", no_training)
    assert _evaluate(grid_file, tmp_path / "second.sqlite") == 0
    out, err = capsys.readouterr()
    assert "training" not in err
    second = json.loads((tmp_path / "second.json").read_text())
    assert second["overall"] == first["overall"]
    assert second["partner_set_version"] == first["partner_set_version"]


def _check_boards(grid_file, db, capsys):
    """The kitchen's own board has a column named by stem and hash and says there is no proxy
    human; the classic board, with the bundled results merged in, never shows the kitchen."""
    kitchen = kitchens.resolve(str(grid_file)).name
    board = ["leaderboard", "--format", "csv", "--db"]
    assert main([*board, str(db), "--layouts", str(grid_file)]) == 0
    assert f",layout:{kitchen}," in capsys.readouterr().out
    assert main(["leaderboard", "--db", str(db), "--layouts", str(grid_file)]) == 0
    footer = " ".join(capsys.readouterr().out.split())  # the terminal wraps it
    assert f"no human-proxy partner on {kitchen}: there are no human games" in footer
    assert main([*board, str(BUNDLED_DB), str(db)]) == 0
    out = capsys.readouterr().out
    assert ",layout:cramped_room," in out and kitchen not in out
    assert main([*board, str(db), "--layouts", str(grid_file), "cramped_room"]) == 2
    assert "on its own" in capsys.readouterr().err


def test_a_submission_that_cannot_play_a_kitchen_fails_before_its_partners_train(
    cache, grid_file, tmp_path, capsys, monkeypatch
):
    agent = tmp_path / "classic_only.py"
    agent.write_text(
        "from ahtbench.agent import IdleAgent\n"
        "def make_agent(layout):\n"
        "    raise FileNotFoundError(f'no checkpoint for {layout}')\n"
    )

    def no_training(*args, **kwargs):
        raise AssertionError("partners trained for a submission that cannot play the kitchen")

    monkeypatch.setattr(kitchen_partners, "train_self_play_partners", no_training)
    args = ["evaluate", str(agent), "--layouts", str(grid_file), "--isolation", "none"]
    assert main([*args, "--db", str(tmp_path / "r.sqlite")]) == 2
    err = capsys.readouterr().err
    assert "raised FileNotFoundError: no checkpoint for my_kitchen_" in err
    assert "Traceback" not in err and "training" not in err


def test_evaluate_no_train_leaves_the_self_play_partners_out(cache, grid_file, tmp_path, capsys):
    assert _evaluate(grid_file, tmp_path / "r.sqlite", "--no-train", "--partners", "[ir]*") == 0
    summary = json.loads((tmp_path / "r.json").read_text())
    assert not any(t["partner_id"].startswith("sp-") for t in summary["tasks"])
    assert "no self-play partners (--no-train)" in capsys.readouterr().err


def test_play_takes_a_partner_of_a_kitchens_set(cache, grid_file, capsys):
    kitchen = kitchens.resolve(str(grid_file)).name
    args = ["play", "--layout", str(grid_file), "--agents"]
    assert main([*args, f"chef/{kitchen}-v1,random"]) == 0
    assert f"chef/{kitchen}-v1 + random scored" in capsys.readouterr().out
    assert main([*args, "chef/cramped_room-v1,random"]) == 2
    err = capsys.readouterr().err
    assert f"unknown partner 'chef/cramped_room-v1' on kitchen {kitchen}: use chef/{kitchen}" in err


def test_partners_list_shows_a_kitchens_set(cache, grid_file, capsys):
    assert main(["partners", "list", "--layout", str(grid_file), "--json", "-"]) == 0
    ids = [d["id"] for d in json.loads(capsys.readouterr().out)]
    assert any(i.startswith("chef-slowed-0.5/my_kitchen_") for i in ids)
    assert not any(i.startswith("human-proxy/") for i in ids)


@pytest.mark.parametrize("kind", UNPLAYABLE)
def test_evaluate_refuses_an_unplayable_grid_before_any_play(kind, cache, tmp_path, capsys):
    path = tmp_path / f"{kind}.txt"
    path.write_text(UNPLAYABLE[kind][0])
    assert _evaluate(path, tmp_path / "r.sqlite") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and UNPLAYABLE[kind][1] in err
    assert not (tmp_path / "r.sqlite").exists()


def test_evaluate_refuses_a_custom_kitchen_beside_a_classic_one(cache, grid_file, tmp_path, capsys):
    assert (
        _evaluate(grid_file, tmp_path / "r.sqlite", "--layouts", "cramped_room", str(grid_file))
        == 2
    )
    assert "on its own" in capsys.readouterr().err


@pytest.mark.parametrize("kind", UNPLAYABLE)
def test_train_reference_refuses_an_unplayable_grid(kind, cache, tmp_path, capsys):
    path = tmp_path / f"{kind}.txt"
    path.write_text(UNPLAYABLE[kind][0])
    args = ["train-reference", "--layouts", str(path), "--out", str(tmp_path / "out")]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and UNPLAYABLE[kind][1] in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("kind", UNPLAYABLE)
def test_serve_refuses_an_unplayable_grid(kind, cache, tmp_path, capsys):
    path = tmp_path / f"{kind}.txt"
    path.write_text(UNPLAYABLE[kind][0])
    assert main(["serve", "--agents", "random", "--layouts", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and UNPLAYABLE[kind][1] in err


def test_train_reference_plan_on_a_kitchen_names_it_by_stem_and_hash(cache, grid_file, capsys):
    args = ["train-reference", "--layouts", str(grid_file), "--entries", "sp", "--plan"]
    assert main(args) == 0
    kitchen = kitchens.resolve(str(grid_file)).name
    assert kitchen in capsys.readouterr().out


def test_train_reference_trains_on_a_kitchen_into_its_named_folder(cache, grid_file, tmp_path):
    from ahtbench import nets

    out = tmp_path / "entries"
    args = ["train-reference", "--layouts", str(grid_file), "--entries", "sp", "--seeds", "0"]
    assert main([*args, "--budget", "smoke", "--out", str(out)]) == 0
    kitchen = kitchens.resolve(str(grid_file)).name
    assert nets.read_manifest(out / kitchen / "sp.pt").layout == kitchen


def test_train_reference_refuses_held_out_partners_of_a_kitchen(cache, grid_file, tmp_path, capsys):
    args = ["train-reference", "--layouts", str(grid_file), "--held-out-partners", str(tmp_path)]
    assert main(args) == 2
    assert "ahtbench evaluate --layouts FILE" in capsys.readouterr().err


def test_default_partner_budget_is_full_and_its_time_is_said_before_training(
    cache, grid_file, monkeypatch
):
    from ahtbench.evaluate import EvalConfig

    assert EvalConfig(path="a.py").partner_budget == "full"
    kitchen = kitchens.resolve(str(grid_file)).name
    said, trained = [], []
    monkeypatch.setattr(
        kitchen_partners,
        "train_self_play_partners",
        lambda *args, **kwargs: trained.append(said[:]),
    )
    kitchen_partners.prepare(kitchen, "full", train=True, say=said.append)
    assert trained == [said]  # said before training began
    steps, seconds = kitchen_partners.self_play_estimate_s(kitchen, "full")
    assert steps == 10_000_000 and 30 < seconds < 600  # at the rate train-reference --plan uses
    assert f"10,000,000 env steps, about {kitchen_partners._duration(seconds)} on 2" in said[0]


def test_an_edited_kept_grid_is_refused(cache, grid_file):
    from ahtbench.overcooked.layouts import LayoutError, get_layout, kitchen_grid_path

    kitchen = kitchens.resolve(str(grid_file)).name
    kept = kitchen_grid_path(kitchen)
    swapped = kept.read_text().replace("1", "#").replace("2", "1").replace("#", "2")
    kept.write_text(swapped)  # still a valid grid, but another kitchen
    with pytest.raises(LayoutError, match="differs from its hash"):
        get_layout(kitchen)
