"""The submission protocol: agent files and policy checkpoints, checked before any code runs."""

import json
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from ahtbench import nets
from ahtbench.hashing import sha256_file
from ahtbench.nets import ActorCritic, CheckpointError, PolicyAgent, PolicyConfig
from ahtbench.overcooked import engine
from ahtbench.overcooked.layouts import LAYOUTS, get_layout
from ahtbench.overcooked.observe import observe
from ahtbench.submission import (
    SubmissionError,
    find_factory,
    inspect_submission,
    load_factory,
    load_module,
)

EXAMPLES = Path(__file__).resolve().parents[1] / "agents" / "examples"
# Tiny networks on a shared 2-core machine: a second OpenMP thread only adds contention.
torch.set_num_threads(1)


def _write(tmp_path, source, name="agent.py"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(source))
    return path


def _obs(layout="cramped_room", n=4):
    return observe(engine.reset(get_layout(layout), n, 0))[0]


def _checkpoint(tmp_path, layout="cramped_room", seed=0):
    model = ActorCritic(PolicyConfig.for_layout(layout), seed=seed)
    path = tmp_path / f"{layout}.pt"
    nets.save_policy(path, model, layout=layout, seed=seed, steps=0, trainer="init")
    return path, model


# -- checking a path without running it ------------------------------------------------------


def test_inspecting_an_agent_file_does_not_run_it(tmp_path):
    marker = tmp_path / "ran"
    path = _write(tmp_path, f"open({str(marker)!r}, 'w').close()\ndef make_agent(layout): ...\n")
    inspect_submission(path)
    assert not marker.exists()


def test_agent_file_sha256_is_of_its_bytes(tmp_path):
    import hashlib

    path = _write(tmp_path, "def make_agent(layout): ...\n")
    assert inspect_submission(path).sha256 == hashlib.sha256(path.read_bytes()).hexdigest()


def test_checkpoint_submission_plays_only_its_layout(tmp_path):
    path, _ = _checkpoint(tmp_path, "coordination_ring")
    assert inspect_submission(path).layouts == ("coordination_ring",)


# -- finding the agent in a module -----------------------------------------------------------


def test_make_agent_is_preferred_over_classes(tmp_path):
    path = _write(
        tmp_path,
        """
        class A:
            def reset(self, n, seed): ...
            def act(self, obs): ...
        def make_agent(layout):
            return "made for " + layout
        """,
    )
    assert find_factory(load_module(path), path.name)("cramped_room") == "made for cramped_room"


def test_single_agent_class_gets_the_layout_name(tmp_path):
    path = _write(
        tmp_path,
        """
        class A:
            def __init__(self, layout):
                self.layout = layout
            def reset(self, n, seed): ...
            def act(self, obs): ...
        """,
    )
    assert find_factory(load_module(path), path.name)("counter_circuit").layout == "counter_circuit"


def test_single_agent_class_without_arguments_is_built_without_them(tmp_path):
    path = _write(
        tmp_path,
        """
        class A:
            def reset(self, n, seed): ...
            def act(self, obs): ...
        """,
    )
    assert type(find_factory(load_module(path), path.name)("cramped_room")).__name__ == "A"


def test_imported_agent_classes_do_not_count(tmp_path):
    path = _write(
        tmp_path,
        """
        from ahtbench.agent import IdleAgent, RandomAgent
        class Mine:
            def reset(self, n, seed): ...
            def act(self, obs): ...
        """,
    )
    assert type(find_factory(load_module(path), path.name)("cramped_room")).__name__ == "Mine"


def test_agent_file_can_import_modules_beside_it(tmp_path):
    (tmp_path / "helper_mod_xyz.py").write_text("VALUE = 41\n")
    path = _write(tmp_path, "import helper_mod_xyz\ndef make_agent(layout):\n    return 1\n")
    assert load_module(path).helper_mod_xyz.VALUE == 41


def test_agent_without_act_is_refused(tmp_path):
    path = _write(tmp_path, "def make_agent(layout):\n    return 42\n")
    with pytest.raises(SubmissionError, match="returned a int, which has no reset or act"):
        load_factory(inspect_submission(path))("cramped_room")


@pytest.mark.parametrize("name", ["random_agent.py", "chef_agent.py", "torch_policy_agent.py"])
def test_example_agent_returns_valid_actions(name):
    agent = load_factory(inspect_submission(EXAMPLES / name))("cramped_room")
    agent.reset(4, 0)
    actions = np.asarray(agent.act(_obs()))
    assert actions.shape == (4,) and actions.min() >= 0 and actions.max() < 6


# -- the checkpoint format -------------------------------------------------------------------


def test_loaded_policy_has_the_saved_weights(tmp_path):
    path, model = _checkpoint(tmp_path)
    loaded, _ = nets.load_policy(path)
    with torch.no_grad():
        assert torch.equal(loaded.logits(_obs()), model.logits(_obs()))


def test_manifest_records_config_seed_and_sha256(tmp_path):
    path, model = _checkpoint(tmp_path, seed=3)
    manifest = json.loads(path.with_suffix(".json").read_text())
    assert (manifest["config"]["hidden"], manifest["seed"], manifest["sha256"]) == (
        [64, 64],
        3,
        sha256_file(path),
    )


def test_same_seed_initialises_the_same_network():
    a, b = (ActorCritic(PolicyConfig.for_layout("cramped_room"), seed=5) for _ in range(2))
    assert all(torch.equal(x, y) for x, y in zip(a.parameters(), b.parameters(), strict=True))


def test_actor_is_jaxmarl_ippo_ff_64_64_tanh():
    model = ActorCritic(PolicyConfig.for_layout("cramped_room"))
    shapes = [tuple(p.shape) for p in model.actor.parameters()]
    assert shapes == [(64, 4 * 5 * 26), (64,), (64, 64), (64,), (6, 64), (6,)] and isinstance(
        model.actor[1], torch.nn.Tanh
    )


def test_policy_agent_repeats_its_actions_for_the_same_seed(tmp_path):
    path, _ = _checkpoint(tmp_path)
    agent = PolicyAgent.from_checkpoint(path)
    runs = []
    for _ in range(2):
        agent.reset(4, 11)
        runs.append([agent.act(_obs()) for _ in range(5)])
    assert np.array_equal(runs[0], runs[1])


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_bundled_example_checkpoint_loads(layout):
    _, manifest = nets.load_policy(EXAMPLES / "checkpoints" / f"{layout}.pt")
    assert manifest.layout == layout


def test_checkpoint_changed_after_saving_is_refused(tmp_path):
    path, _ = _checkpoint(tmp_path)
    path.write_bytes(path.read_bytes() + b"\0")
    with pytest.raises(CheckpointError, match="does not match the manifest"):
        nets.load_policy(path)


def test_manifest_with_unknown_format_is_refused(tmp_path):
    path, _ = _checkpoint(tmp_path)
    manifest = json.loads(path.with_suffix(".json").read_text())
    path.with_suffix(".json").write_text(json.dumps(manifest | {"format": "other-v9"}))
    with pytest.raises(CheckpointError, match="format 'other-v9'"):
        nets.read_manifest(path)


def test_manifest_for_another_layout_shape_is_refused(tmp_path):
    path, _ = _checkpoint(tmp_path)
    manifest = json.loads(path.with_suffix(".json").read_text())
    path.with_suffix(".json").write_text(json.dumps(manifest | {"layout": "counter_circuit"}))
    with pytest.raises(CheckpointError, match="does not fit layout counter_circuit"):
        nets.read_manifest(path)


def test_write_your_agent_example_is_a_valid_submission(tmp_path):
    import re

    readme = (EXAMPLES / "README.md").read_text()
    source = re.search(r"```python\n(# my_agent\.py.*?)```", readme, re.S).group(1)
    path = _write(tmp_path, source, name="my_agent.py")
    agent = load_factory(inspect_submission(path))("cramped_room")
    agent.reset(4, 0)
    actions = np.asarray(agent.act(_obs()))
    assert actions.shape == (4,) and actions.min() >= 0 and actions.max() < 6


# -- an agent file's training seeds (--agent-seed) ---------------------------------------------

SEEDED = """
from ahtbench.agent import IdleAgent

def make_agent(layout, seed=0):
    agent = IdleAgent()
    agent.seed = seed
    return agent
"""


def test_agent_seed_is_passed_to_make_agent(tmp_path):
    path = _write(tmp_path, SEEDED)
    assert load_factory(inspect_submission(path, agent_seed=2))("cramped_room").seed == 2


def test_without_an_agent_seed_make_agent_gets_the_layout_alone(tmp_path):
    path = _write(tmp_path, SEEDED.replace("seed=0", "seed='not passed'"))
    assert load_factory(inspect_submission(path))("cramped_room").seed == "not passed"


def test_an_agent_seed_names_the_submission(tmp_path):
    submission = inspect_submission(_write(tmp_path, SEEDED, "entry.py"), agent_seed=1)
    assert submission.default_name == "entry seed 1"
    assert submission.describe() == "agent file entry.py (seed 1)"
    assert inspect_submission(tmp_path / "entry.py").default_name == "entry"


@pytest.mark.parametrize(
    "source",
    [
        "def make_agent(layout): ...\n",
        "class A:\n    def reset(self, n, s): ...\n    def act(self, o): ...\n",
    ],
)
def test_an_agent_seed_for_a_file_that_takes_none_is_refused_before_it_runs(tmp_path, source):
    marker = tmp_path / "ran"
    path = _write(tmp_path, f"open({str(marker)!r}, 'w').close()\n{source}")
    with pytest.raises(SubmissionError, match="takes no --agent-seed: give it a make_agent"):
        inspect_submission(path, agent_seed=1)
    assert not marker.exists()


def test_an_agent_seed_for_a_make_agent_bound_otherwise_is_checked_when_it_loads(tmp_path):
    path = _write(
        tmp_path, "from ahtbench.agent import IdleAgent\nmake_agent = lambda layout: IdleAgent()\n"
    )
    with pytest.raises(SubmissionError, match="takes no --agent-seed"):
        load_factory(inspect_submission(path, agent_seed=1))


def test_an_agent_seed_for_a_checkpoint_is_refused(tmp_path):
    path, _ = _checkpoint(tmp_path)
    with pytest.raises(SubmissionError, match="takes no --agent-seed"):
        inspect_submission(path, agent_seed=1)


def test_a_negative_agent_seed_is_refused(tmp_path):
    with pytest.raises(SubmissionError, match="--agent-seed must be 0 or more"):
        inspect_submission(_write(tmp_path, SEEDED), agent_seed=-1)


def test_a_missing_checkpoint_says_so(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        PolicyAgent.from_checkpoint(tmp_path / "sp-seed7.pt")
