"""The C fast paths compute what the numpy code they replace computes, and a machine that
cannot build them falls back to that code."""

import numpy as np
import pytest

from ahtbench import native
from ahtbench.overcooked import engine
from ahtbench.overcooked.layouts import LAYOUTS, parse_grid
from ahtbench.overcooked.observe import cell_codes

CUSTOM = parse_grid(
    """
    XXPXXXX
    O 1   S
    X XX  P
    D   2 X
    XXXXXXX
    """,
    name="custom",
)


def _both(monkeypatch, fn):
    """fn() with the C paths, then without them."""
    with_c = fn()
    with monkeypatch.context() as m:
        m.setattr(native, "load", lambda source: None)
        without = fn()
    return with_c, without


@pytest.mark.parametrize("layout", [*LAYOUTS.values(), CUSTOM], ids=lambda x: x.name)
def test_c_engine_and_cell_codes_equal_numpys_over_whole_episodes(layout, monkeypatch):
    if native.load(engine._C_SOURCE) is None:
        pytest.skip(engine.implementation())
    rng = np.random.default_rng(0)
    state = engine.reset(layout, 64, 1)
    events = np.zeros(3)
    for _ in range(engine.HORIZON):
        actions = rng.integers(0, 6, (64, 2))
        actions[rng.random((64, 2)) < 0.4] = engine.Action.INTERACT  # reach every interaction
        c, numpy = _both(monkeypatch, lambda s=state, a=actions: engine.step(s, a))
        for x, y in zip(
            (*(getattr(c[0], f) for f in ("pos", "facing", "held", "cells", "time")), *c[1:]),
            (
                *(getattr(numpy[0], f) for f in ("pos", "facing", "held", "cells", "time")),
                *numpy[1:],
            ),
            strict=True,
        ):
            assert x.dtype == y.dtype and np.array_equal(x, y)
        state = c[0]
        codes_c, codes_numpy = _both(monkeypatch, lambda s=state: cell_codes(s))
        assert codes_c.dtype == codes_numpy.dtype and np.array_equal(codes_c, codes_numpy)
        events += [c[1].sum() > 0, (c[2] == 3).any(), (c[2] == 5).any()]
    if layout.name == "cramped_room":  # deliveries, onions in pots and soups taken all happened
        assert events.min() > 0


def test_a_state_of_views_and_read_only_arrays_steps_the_same(monkeypatch):
    state = engine.reset(LAYOUTS["cramped_room"], 8, 0)
    for x in (state.pos, state.cells):
        x.setflags(write=False)
    actions = np.full((2, 8), engine.Action.INTERACT).T  # a transposed view
    c, numpy = _both(monkeypatch, lambda: engine.step(state, actions))
    assert np.array_equal(c[0].pos, numpy[0].pos) and np.array_equal(c[0].cells, numpy[0].cells)


def test_no_games_step_to_no_games(backend):
    state = engine.reset(LAYOUTS["cramped_room"], 3, 0)[np.zeros(3, bool)]
    new, reward, shaped, done = engine.step(state, np.zeros((0, 2), np.int64))
    assert new.n_games == 0 and reward.shape == (0,) and shaped.shape == (0, 2)
    assert cell_codes(new).shape == (2, 0, LAYOUTS["cramped_room"].n_cells)


def test_a_source_that_does_not_compile_falls_back_and_says_why(tmp_path, monkeypatch):
    monkeypatch.setenv("AHTBENCH_CACHE", str(tmp_path / "cache"))
    bad = tmp_path / "bad.c"
    bad.write_text("this is not C\n")
    assert native.load(bad) is None
    assert "could not build bad.c" in native.status(bad, "numpy")


@pytest.fixture
def tiny_source(tmp_path, monkeypatch):
    """A C file of one function, built into a cache of its own."""
    monkeypatch.setenv("AHTBENCH_CACHE", str(tmp_path / "cache"))
    source = tmp_path / "fine.c"
    source.write_text("int one(void) { return 1; }\n")
    return source


def test_a_missing_compiler_falls_back(tiny_source, tmp_path, monkeypatch):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    assert native.load(tiny_source) is None
    assert "no-such-compiler" in native.status(tiny_source, "numpy")


def test_a_built_library_is_cached_under_ahtbench_cache(tiny_source, tmp_path):
    lib = native.load(tiny_source)
    if lib is None:
        pytest.skip(native.status(tiny_source, "numpy"))
    assert lib.one() == 1 and native.status(tiny_source, "numpy") == "c"
    assert [p.suffix for p in (tmp_path / "cache").iterdir()] == [".so"]


def test_editing_an_included_file_rebuilds(tmp_path, monkeypatch):
    """The cache key covers the files a source includes from beside it (kernels.c's parts)."""
    monkeypatch.setenv("AHTBENCH_CACHE", str(tmp_path / "cache"))
    source, part = tmp_path / "main.c", tmp_path / "part.h"
    source.write_text('#include "part.h"\nint value(void) { return VALUE; }\n')
    part.write_text("#define VALUE 1\n")
    first = native.load(source)
    if first is None:
        pytest.skip(native.status(source, "numpy"))
    part.write_text("#define VALUE 2\n")
    native.load.cache_clear()  # a new process would not have it
    assert first.value() == 1 and native.load(source).value() == 2
    assert len(list((tmp_path / "cache").glob("main-*.so"))) == 2
