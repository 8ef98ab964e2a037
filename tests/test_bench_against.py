"""`ahtbench bench train|evaluate --against REV`: another revision's code timed in the same run."""

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from ahtbench.bench import against
from ahtbench.cli import main

TINY_TRAIN = ["--steps", "256", "--games", "4", "--rollout-steps", "16", "--minibatches", "2"]

# A stand-in for an old revision: its `bench evaluate` knows --episodes only, and it has no
# `bench train`.
OLD_MAIN = """
import argparse, json, sys
p = argparse.ArgumentParser(prog="ahtbench")
kinds = p.add_subparsers(dest="command").add_parser("bench").add_subparsers(dest="kind")
ev = kinds.add_parser("evaluate")
ev.add_argument("--episodes", type=int)
ev.add_argument("--json")
args = p.parse_args()
if args.kind != "evaluate":
    sys.exit("no such command")
figures = {"env_steps_per_s": 1.0, "wall_s": 2.0}
json.dump({"first": figures, "stored": figures}, open(args.json, "w"))
"""


def _git(repo: Path, *args: str) -> None:
    subprocess.run(
        ["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t", *args],
        check=True,
        capture_output=True,
    )


def _repo(path: Path, files: dict[str, str] | None = None, package: Path | None = None) -> Path:
    """A git repository of one commit: the given files, or a copy of the package `package`."""
    path.mkdir()
    if package is not None:
        shutil.copytree(package, path / "ahtbench", ignore=shutil.ignore_patterns("__pycache__"))
    for name, text in (files or {}).items():
        (path / name).parent.mkdir(parents=True, exist_ok=True)
        (path / name).write_text(text)
    _git(path, "init", "-q")
    _git(path, "add", ".")
    _git(path, "commit", "-q", "-m", "one")
    return path


@pytest.fixture
def old_repo(tmp_path, monkeypatch):
    """Our side and the revision compared are both this tiny old-style repository."""
    repo = _repo(tmp_path / "repo", {"ahtbench/__init__.py": "", "ahtbench/__main__.py": OLD_MAIN})
    monkeypatch.setenv("AHTBENCH_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(against, "repo_root", lambda: repo)
    return repo


def _error_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1
    return err


def test_an_unknown_revision_is_one_line_and_exit_code_2(old_repo, capsys):
    assert main(["bench", "evaluate", "--against", "no-such-rev"]) == 2
    assert "no such revision" in _error_line(capsys)


def test_a_tree_outside_git_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(against, "repo_root", lambda: tmp_path)
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path.parent))
    assert main(["bench", "evaluate", "--against", "HEAD"]) == 2
    assert "not one" in _error_line(capsys)


def test_a_revision_without_the_command_is_refused(old_repo, capsys):
    assert main(["bench", "train", "--against", "HEAD", "--steps", "256"]) == 2
    assert "has no `ahtbench bench train`" in _error_line(capsys)


def test_an_option_the_revision_lacks_is_refused_by_name(old_repo, capsys):
    assert main(["bench", "evaluate", "--against", "HEAD", "--workers", "1"]) == 2
    assert "has no --workers" in _error_line(capsys)


def test_both_sides_run_with_the_options_they_share_in_alternating_order(old_repo, tmp_path):
    out = tmp_path / "against.json"
    args = ["bench", "evaluate", "--against", "HEAD", "--episodes", "3", "--rounds", "3"]
    assert main([*args, "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["options"] == ["--episodes", "3"]
    assert result["order"] == ["ours", "HEAD", "HEAD", "ours", "ours", "HEAD"]
    assert result["summary"]["stored.wall_s"]["ratio"] == 1.0
    assert (tmp_path / "cache" / against.WORKTREES / result["sha"] / "ahtbench").is_dir()


@pytest.mark.slow
def test_bench_train_against_a_revision_reports_both_rates_and_their_ratio(tmp_path, monkeypatch):
    package = Path(against.__file__).resolve().parents[1]
    repo = _repo(tmp_path / "repo", package=package)
    monkeypatch.setattr(against, "repo_root", lambda: repo)
    monkeypatch.setenv("AHTBENCH_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "against.json"
    args = ["bench", "train", "--against", "HEAD", "--threads", "1", *TINY_TRAIN]
    assert main([*args, "--rounds", "1", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    rate = result["summary"]["env_steps_per_s"]
    assert rate["ratio"] == rate["ours"] / rate["theirs"] and rate["theirs"] > 0
    assert result["ours"][0]["env_steps"] == result["theirs"][0]["env_steps"] == 256
