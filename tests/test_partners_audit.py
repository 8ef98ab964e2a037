"""`ahtbench partners audit`: per held-out partner, R_floor, the chef, R_ref, the reference
entries' spread and informativeness, checked against a synthetic results file."""

from __future__ import annotations

import contextlib
import io
import json
import math

import numpy as np
import pytest

from ahtbench import cli
from ahtbench import leaderboard as lb
from ahtbench.evaluate.references import FLOOR
from ahtbench.store import Store
from tests.test_leaderboard import LAYOUTS, _add, _newest_id, _task_means


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    path = tmp_path_factory.mktemp("audit") / "results.sqlite"
    with Store(path) as s:
        _add(s, "reference:chef", "ahtbench.scripted:ScriptedChef", 160, reference=True)
        _add(s, FLOOR.name, FLOOR.factory, 40, reference=True, scales={"biased": 4.0})
        _add(s, "SP", "/repo/agents/reference/sp.py", 90)
        _add(s, "BR(8)", "/repo/agents/reference/br8.py", 120)
        _add(s, "mine", "/home/me/my_agent.py", 60)  # not a reference entry
    return path


@pytest.fixture(scope="module")
def audits(db):
    return {(a.layout, a.partner_id): a for a in lb.audit_partners(lb.load_results([db]))}


def test_every_partner_of_every_layout_is_audited(audits):
    assert len(audits) == 3 * len(LAYOUTS)


def test_audit_numbers_are_the_stores(db, audits):
    means = {name: _task_means(db, _newest_id(db, name)) for name in ("reference:chef", FLOOR.name)}
    entries = {name: _task_means(db, _newest_id(db, name)) for name in ("SP", "BR(8)")}
    for (layout, pid), a in audits.items():
        task = (layout, pid)
        assert a.floor_return == pytest.approx(means[FLOOR.name][task])
        assert a.chef_return == pytest.approx(means["reference:chef"][task])
        assert a.reference_return == pytest.approx(a.chef_return)  # the chef is the only one
        assert set(a.entry_returns) == {"SP", "BR(8)"}  # "mine" is no reference entry
        spread = abs(entries["SP"][task] - entries["BR(8)"][task])
        assert a.entry_spread == pytest.approx(spread)
        assert a.best_entry == max(entries, key=lambda e: entries[e][task])


def test_a_partner_the_best_reference_adds_under_one_soup_to_is_not_informative(audits):
    for (_, pid), a in audits.items():
        assert a.informative == (a.gap >= 20)
        assert a.informative == (not pid.startswith("chef-onion-only/"))


def _cli(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(["partners", "audit", *argv])
    return code, out.getvalue(), err.getvalue()


def test_cli_writes_the_audit_as_json_for_one_layout(db, tmp_path):
    code, out, err = _cli(
        ["--db", str(db), "--layout", "cramped_room", "--json", str(tmp_path / "a.json")]
    )
    payload = json.loads((tmp_path / "a.json").read_text())
    rows = payload["partners"]
    assert code == 0 and {r["layout"] for r in rows} == {"cramped_room"} and len(rows) == 3, err
    onion = next(r for r in rows if r["partner_id"].startswith("chef-onion-only/"))
    assert onion["informative"] is False and onion["gap"] < 20
    assert "cramped_room: 2 of 3 partners informative; left out: chef-onion-only" in out


def test_cli_without_a_floor_run_says_no_partner_is_informative(tmp_path):
    path = tmp_path / "r.sqlite"
    with Store(path) as s:
        _add(s, "reference:chef", "ahtbench.scripted:ScriptedChef", 160, reference=True)
        _add(s, "SP", "/repo/agents/reference/sp.py", 90)
    audit = lb.audit_partners(lb.load_results([path]))
    assert all(math.isnan(a.floor_return) and not a.informative for a in audit)
    assert np.isfinite([a.chef_return for a in audit]).all()


def test_cli_unknown_layout_exits_2_with_one_line(db):
    code, _, err = _cli(["--db", str(db), "--layout", "nowhere"])
    assert code == 2 and err.strip().startswith("error: ") and "\n" not in err.strip()
