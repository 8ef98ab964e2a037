"""The fixed players' C paths (`ahtbench.mlp_kernel`, `partners/bc.c`) decide exactly as the torch
and numpy code they replace: the same logits and probabilities, bit for bit, and the same actions
over whole episodes, for every bundled checkpoint and BC partner on the five layouts."""

from pathlib import Path

import numpy as np
import pytest
import torch

from ahtbench import mlp_kernel
from ahtbench.nets import PolicyAgent, load_policy
from ahtbench.overcooked import engine
from ahtbench.overcooked.layouts import LAYOUTS, get_layout
from ahtbench.overcooked.observe import observe
from ahtbench.partners import bc as bc_play
from ahtbench.scripted import ScriptedChef

REPO = Path(__file__).resolve().parents[1]
GAMES = 32  # the C path's rows are independent of the batch from MIN_ROWS up


@pytest.fixture(autouse=True)
def one_torch_thread():
    """As the evaluator plays partners: a second math thread only contends for the cores."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _checkpoints(layout: str) -> list[Path]:
    return [
        *sorted((REPO / "partners" / "self-play" / layout).glob("*.pt")),
        REPO / "agents" / "examples" / "checkpoints" / f"{layout}.pt",
        *sorted((REPO / "agents" / "reference" / layout).glob("*.pt")),
    ]


def _episode(layout: str, steps: list) -> None:
    """One 400-step episode of GAMES games per player, the chef in seat 1: steps[j](obs of
    seat 0) -> seat-0 actions, for games [j * GAMES, (j + 1) * GAMES), checks what it must."""
    n = GAMES * len(steps)
    state = engine.reset(get_layout(layout), n, 7)
    chef = ScriptedChef(layout)
    chef.reset(n, 8)
    for _ in range(engine.HORIZON):
        obs = observe(state)
        mine = np.concatenate(
            [step(obs[0, j * GAMES : (j + 1) * GAMES]) for j, step in enumerate(steps)]
        )
        state, *_ = engine.step(state, np.stack([mine, chef.act(obs[1])], axis=1))


def _bits(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(x).view(np.uint8)


def _checked_policy(path: Path):
    fast = PolicyAgent.from_checkpoint(path)
    assert fast._actor.in_c, f"{path}: the C kernel disagreed with torch on its probe"
    reference = PolicyAgent(load_policy(path)[0])  # the torch path
    return _lockstep(fast, reference, lambda obs: (fast.logits(obs), reference.logits(obs)), path)


def _lockstep(fast, reference, outputs, path: Path, seed: int = 3):
    """A player for `_episode` that plays `fast`, asserting at every step that `outputs(obs)`
    gives the same bits for both and that both choose the same actions."""
    fast.reset(GAMES, seed)
    reference.reset(GAMES, seed)

    def step(obs):
        mine, torchs = outputs(obs)
        assert np.array_equal(_bits(mine), _bits(torchs)), path
        actions = fast.act(obs)
        assert np.array_equal(actions, reference.act(obs)), path
        return actions

    return step


@pytest.mark.parametrize("layout", LAYOUTS)
def test_checkpoint_players_choose_torchs_actions_from_torchs_logits(layout):
    if mlp_kernel.status() != "c":
        pytest.skip(mlp_kernel.status())
    _episode(layout, [_checked_policy(path) for path in _checkpoints(layout)])


def _checked_bc(path: Path, **play):
    fast = bc_play.BCAgent(path, **play)
    assert fast._forward.in_c, f"{path}: the C kernel disagreed with torch on its probe"
    reference = bc_play.BCAgent(path, **play)
    net, kind = reference.net, reference.feature_kind

    def torch_probabilities(obs):  # BCAgent.probabilities before the C paths
        with torch.no_grad():
            x = torch.from_numpy(bc_play.FEATURES_NUMPY[kind](obs, reference.layout))
            return torch.softmax(net(x).double(), dim=1).numpy()

    def numpy_act(obs):  # BCAgent.act before the C paths: the choice in numpy
        u = reference._rng.random(len(obs)) if reference.stochastic else None
        return reference._choose(obs, torch_probabilities(obs), u)

    reference.act = numpy_act
    outputs = lambda obs: (fast.probabilities(obs), torch_probabilities(obs))  # noqa: E731
    return _lockstep(fast, reference, outputs, path, seed=5)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_bc_partners_choose_torchs_actions_from_torchs_probabilities(layout):
    """Sampled as registered, and the most likely action with and without the anti-stuck rule
    (bc.c's `bc_choose` against the numpy choice)."""
    if mlp_kernel.status() != "c" or bc_play.native.load(bc_play._C_SOURCE) is None:
        pytest.skip(mlp_kernel.status())
    families = ("human-proxy", "bc-train")
    paths = [REPO / "partners" / "bc" / f / f"{layout}-v1.pt" for f in families]
    players = [_checked_bc(path) for path in paths]
    players += [_checked_bc(paths[0], stochastic=False, stuck_steps=k) for k in (0, 2)]
    _episode(layout, players)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_hand_features_in_c_equal_numpys_for_both_seats(layout):
    if bc_play.native.load(bc_play._C_SOURCE) is None:
        pytest.skip("no C compiler")
    kitchen = get_layout(layout)
    rng = np.random.default_rng(0)
    state = engine.reset(kitchen, 64, 1)
    for _ in range(engine.HORIZON):
        actions = rng.integers(0, 6, (64, 2))
        actions[rng.random((64, 2)) < 0.4] = engine.Action.INTERACT
        state, *_ = engine.step(state, actions)
        for obs in observe(state):
            c, numpy = (
                bc_play.hand_features(obs, kitchen),
                bc_play.hand_features_numpy(obs, kitchen),
            )
            assert c.dtype == numpy.dtype and np.array_equal(_bits(c), _bits(numpy))


def test_frozen_mlp_plays_torch_below_min_rows_and_for_unknown_modules():
    net = torch.nn.Sequential(torch.nn.Linear(8, 16), torch.nn.Sigmoid(), torch.nn.Linear(16, 6))
    assert not mlp_kernel.FrozenMLP(net).in_c  # no kernel for sigmoid: torch plays it
    relu = torch.nn.Sequential(torch.nn.Linear(8, 16), torch.nn.ReLU(), torch.nn.Linear(16, 6))
    frozen = mlp_kernel.FrozenMLP(relu)
    x = np.random.default_rng(0).standard_normal((mlp_kernel.MIN_ROWS - 1, 8)).astype(np.float32)
    with torch.no_grad():
        assert np.array_equal(_bits(frozen(x)), _bits(relu(torch.from_numpy(x)).numpy()))


@pytest.mark.parametrize("rows", [4, 5, 7, 9, 15, 17, 33])
def test_frozen_mlp_rows_in_blocks_and_tails_get_torchs_bits(rows):
    """The kernel plays hidden layers two rows and the output layer eight rows at a time: every
    remainder of those blocks gives torch's bits too."""
    path = REPO / "agents" / "examples" / "checkpoints" / "counter_circuit.pt"
    model = load_policy(path)[0]
    frozen = mlp_kernel.FrozenMLP(model.actor, codes=True)
    assert frozen.in_c
    state = engine.reset(get_layout("counter_circuit"), rows, 5)
    obs = observe(state)[0].reshape(rows, -1)
    with torch.no_grad():
        torchs = model.actor(torch.from_numpy(obs).float()).numpy()
    assert np.array_equal(_bits(frozen(obs)), _bits(torchs))


def test_sampling_in_c_draws_numpys_actions():
    rng = np.random.default_rng(11)
    logits = (rng.standard_normal((3000, 6)) * rng.choice([0.01, 1, 30, 1e5], (3000, 1))).astype(
        np.float32
    )
    logits[:50] = 0.0  # ties everywhere
    logits[50, 1] = np.nan
    logits[51, :] = -np.inf
    logits[52, 4] = np.inf
    u = rng.random(len(logits))
    assert mlp_kernel._c_sampler_agrees()
    c = mlp_kernel.sample_softmax(logits, u)
    with np.errstate(invalid="ignore"):  # the infinite row's inf - inf
        assert np.array_equal(c, mlp_kernel.sample_softmax_numpy(logits, u))
    assert np.array_equal(mlp_kernel._sample_c(logits, u), c)
    assert c.dtype == np.int64 and set(np.unique(c)) <= set(range(6))


@pytest.mark.parametrize("stochastic", [True, False])
def test_bc_choice_in_c_equals_numpys_for_stuck_and_free_games(stochastic):
    """bc.c's `bc_choose` against `BCAgent._choose` on made-up probabilities: most games stuck
    (their last places all this one), some with all their mass on one action; the draws lie
    on the running sums numpy computes or the next float above, so that a sum one bit off
    changes an action."""
    if bc_play.native.load(bc_play._C_SOURCE) is None:
        pytest.skip("no C compiler")
    path = REPO / "partners" / "bc" / "human-proxy" / "cramped_room-v1.pt"
    fast, slow = (bc_play.BCAgent(path, stochastic=stochastic) for _ in range(2))
    kitchen, n, rng = get_layout("cramped_room"), 512, np.random.default_rng(4)
    state = engine.reset(kitchen, n, 2)
    fast.reset(n, 9)
    slow.reset(n, 9)
    for _ in range(60):
        obs = observe(state)[0]
        probs = rng.random((n, 6)) ** 4 * (rng.random((n, 6)) < 0.7)
        probs[::7] = np.eye(6)[rng.integers(0, 6, len(probs[::7]))]
        stuck = rng.random(n) < 0.6
        where = bc_play._place(obs)
        for agent in (fast, slow):
            agent._where[stuck] = where[stuck, None]
        cdf = slow._unstuck(probs, where).cumsum(1)
        u = cdf[np.arange(n), rng.integers(0, 6, n)]
        u = np.where(rng.random(n) < 0.5, u, np.nextafter(u, np.inf))
        fast.probabilities = lambda _obs, p=probs: p
        fast._rng = _Draws(u if stochastic else None)
        got, want = fast.act(obs), slow._choose(obs, probs, u if stochastic else None)
        assert np.array_equal(got, want)
        assert np.array_equal(fast._where, slow._where) and np.array_equal(fast._acted, slow._acted)
        state, *_ = engine.step(state, rng.integers(0, 6, (n, 2)))


class _Draws:
    """A generator whose `random(n)` gives chosen draws."""

    def __init__(self, u):
        self.u = u

    def random(self, n):
        return self.u
