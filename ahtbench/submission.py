"""What `ahtbench evaluate` accepts as a submission, and how one becomes an `Agent`.

Three kinds of submission:

* a Python file (``my_agent.py``) that defines ``make_agent(layout: str) -> Agent``, or else
  exactly one class following the `Agent` protocol (``reset`` and ``act``; subclassing
  ``ahtbench.Agent`` is optional) whose constructor takes no argument or the layout name. Files it
  reads outside its own folder are declared in the file, read without running it:
  ``AHTBENCH_FILES = ["../weights/policy.pt"]`` (relative to its folder; the evaluator must
  allow a folder outside it with ``--allow-path``, `ahtbench.sandbox.declared`);
* a policy checkpoint ``NAME.pt`` with its manifest ``NAME.json`` (see `ahtbench.nets`), played by
  `ahtbench.nets.PolicyAgent` on the layout it was trained for;
* an ONNX model ``NAME.onnx`` that follows the contract of `ahtbench.interop.onnx_agent`,
  played by `ahtbench.interop.onnx_agent.OnnxAgent` (the ``onnx`` extra).

An agent file whose ``make_agent(layout, seed=0)`` takes a seed loads any of its training seeds
(a reference entry is one such file for all of them): ``--agent-seed K`` passes ``seed=K``, and
the seed is part of the submission's identity (`Submission.agent_seed`).

`inspect_submission` checks a path without running any of its code (the evaluator process never
imports a submission); `load_factory` runs it and is called only inside the sandbox process.
"""

from __future__ import annotations

import ast
import hashlib
import importlib.util
import inspect
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

from ahtbench.agent import Agent
from ahtbench.errors import UserError

PYTHON_SUFFIX = ".py"
CHECKPOINT_SUFFIX = ".pt"
ONNX_SUFFIX = ".onnx"
EXAMPLES_HINT = "see agents/examples/"
DECLARED_FILES = "AHTBENCH_FILES"
MAX_MESSAGE = 400
SEED_PARAMETER = "seed"
AGENT_SEED_HELP = (
    "pick training seed K of an agent file whose make_agent(layout, seed=0) takes one: it is "
    "called as make_agent(layout, seed=K), and a reference entry's file then loads seed K's "
    "checkpoint (default: make_agent(layout))"
)


class SubmissionError(UserError):
    """A submission that cannot be evaluated: what went wrong, in one line."""

    def __init__(self, message: str) -> None:
        super().__init__(one_line(message))


def one_line(text: str, limit: int = MAX_MESSAGE) -> str:
    """Collapse whitespace (newlines included) and cut to `limit` characters."""
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


@dataclass(frozen=True)
class Submission:
    """A checked submission path; nothing in it has run.

    Attributes:
        path: absolute path of the .py file, .pt checkpoint or .onnx model.
        kind: "python", "checkpoint" or "onnx".
        sha256: hex digest of the file (for a checkpoint: of the .pt and its manifest together).
        layouts: the only layouts it can play (a checkpoint's, an ONNX model's), or None
            for any layout.
        files: absolute paths of the files and folders it declares it reads (AHTBENCH_FILES), as
            declared (not resolved); under --isolation bwrap it can read only these besides its
            own folder, and they must lie inside it or a folder allowed with --allow-path
            (`ahtbench.sandbox.declared`).
        agent_seed: the seed passed as ``make_agent(layout, seed=agent_seed)``, or None for
            ``make_agent(layout)``.
    """

    path: Path
    kind: str
    sha256: str
    layouts: tuple[str, ...] | None = None
    files: tuple[Path, ...] = ()
    agent_seed: int | None = None

    @property
    def default_name(self) -> str:
        seed = "" if self.agent_seed is None else f" seed {self.agent_seed}"
        return self.path.stem + seed

    def describe(self) -> str:
        kind = {"python": "agent file", "onnx": "ONNX model"}.get(self.kind, "checkpoint")
        seed = "" if self.agent_seed is None else f" (seed {self.agent_seed})"
        return f"{kind} {self.path.name}{seed}"


def inspect_submission(path: str | Path, agent_seed: int | None = None) -> Submission:
    """Check that `path` is a submission ahtbench can evaluate, without running its code.

    Args:
        path: an agent .py file or a checkpoint .pt.
        agent_seed: the seed its ``make_agent(layout, seed=...)`` is called with (None: none).

    Raises:
        SubmissionError: missing path, a directory, an unsupported extension, a Python syntax
            error, a checkpoint whose manifest is missing, malformed or does not match, or an
            agent seed for a submission that takes none.
    """
    p = Path(path).expanduser()
    if not p.exists():
        raise SubmissionError(
            f"submission {path} does not exist; pass an agent .py file or a "
            f"checkpoint .pt ({EXAMPLES_HINT})"
        )
    if p.is_dir():
        raise SubmissionError(
            f"submission {path} is a directory; pass the agent .py file or "
            f"checkpoint .pt inside it ({EXAMPLES_HINT})"
        )
    p = p.resolve()
    if agent_seed is not None and agent_seed < 0:
        raise SubmissionError(f"--agent-seed must be 0 or more, got {agent_seed}")
    if p.suffix == PYTHON_SUFFIX:
        source = p.read_bytes()
        try:
            compile(source, str(p), "exec", dont_inherit=True)
        except SyntaxError as err:
            if err.lineno is None:  # e.g. null bytes: not text Python can read at all
                raise SubmissionError(
                    f"agent file {p.name} is not Python source: {err.msg}"
                ) from None
            raise SubmissionError(
                f"agent file {p.name} has a syntax error at line {err.lineno}: {err.msg}"
            ) from None
        except ValueError as err:
            raise SubmissionError(f"agent file {p.name} is not Python source: {err}") from None
        files = declared_files(p, source)
        if agent_seed is not None:
            check_takes_seed(p, source)
        sha256 = hashlib.sha256(source).hexdigest()
        return Submission(p, "python", sha256, files=files, agent_seed=agent_seed)
    if p.suffix == CHECKPOINT_SUFFIX:
        if agent_seed is not None:
            raise SubmissionError(
                f"checkpoint {p.name} is one trained agent and takes no --agent-seed; pass the "
                "checkpoint of the seed you want, or an agent file whose make_agent(layout, "
                "seed=0) loads it"
            )
        from ahtbench.nets import CheckpointError, manifest_path, read_manifest  # imports torch

        try:
            manifest = read_manifest(p)
        except CheckpointError as err:
            raise SubmissionError(str(err)) from None
        digest = hashlib.sha256(p.read_bytes() + manifest_path(p).read_bytes()).hexdigest()
        return Submission(p, "checkpoint", digest, layouts=(manifest.layout,))
    if p.suffix == ONNX_SUFFIX:
        from ahtbench.interop.onnx_agent import inspect_onnx

        contract = inspect_onnx(p)  # its errors are UserErrors of one line already
        digest = hashlib.sha256(p.read_bytes()).hexdigest()
        return Submission(p, "onnx", digest, layouts=contract.layouts())
    if p.suffix == ".json" and p.with_suffix(CHECKPOINT_SUFFIX).is_file():
        raise SubmissionError(
            f"{p.name} is a checkpoint manifest; pass the checkpoint "
            f"{p.with_suffix(CHECKPOINT_SUFFIX).name} itself"
        )
    raise SubmissionError(
        f"submission {p.name} has extension {p.suffix or '(none)'!r}; expected an agent .py file, "
        f"a checkpoint .pt or an ONNX model .onnx ({EXAMPLES_HINT})"
    )


def declared_files(path: Path, source: bytes) -> tuple[Path, ...]:
    """The paths an agent file declares in a top-level ``AHTBENCH_FILES = [...]`` literal,
    made absolute against its folder; read from the syntax tree, without running the file.

    Raises:
        SubmissionError: AHTBENCH_FILES is not a literal list of strings, or names a missing path.
    """
    value = None
    for node in ast.parse(source, str(path)).body:
        targets = node.targets if isinstance(node, ast.Assign) else []
        if isinstance(node, ast.AnnAssign) and node.value is not None:
            targets = [node.target]
        if any(isinstance(t, ast.Name) and t.id == DECLARED_FILES for t in targets):
            value = node.value
    if value is None:
        return ()
    try:
        names = ast.literal_eval(value)
    except ValueError:
        names = None
    if not isinstance(names, list | tuple) or not all(isinstance(n, str) for n in names):
        raise SubmissionError(
            f"agent file {path.name}: {DECLARED_FILES} must be a literal list of path strings, "
            f'e.g. {DECLARED_FILES} = ["../weights/policy.pt"]'
        )
    files = []
    for name in names:
        # kept as declared (made absolute), so that a refusal names the entry itself; the
        # sandbox resolves symlinks before it checks or binds anything
        target = Path(os.path.normpath(path.parent / Path(name).expanduser()))
        if not target.exists():
            raise SubmissionError(
                f"agent file {path.name}: {DECLARED_FILES} names {name}, which does not exist "
                f"({target})"
            )
        files.append(target)
    return tuple(dict.fromkeys(files))


def check_takes_seed(path: Path, source: bytes) -> None:
    """Refuse an agent file whose top-level ``def make_agent`` has no `seed` parameter (read from
    the syntax tree; a make_agent bound some other way is checked when it loads).

    Raises:
        SubmissionError: no make_agent function, or one without a seed parameter.
    """
    body = ast.parse(source, str(path)).body
    defs = [n for n in body if isinstance(n, ast.FunctionDef) and n.name == "make_agent"]
    if not defs:
        bound = {
            t.id
            for n in body
            if isinstance(n, ast.Assign)
            for t in n.targets
            if isinstance(t, ast.Name)
        }
        bound |= {
            a.asname or a.name for n in body if isinstance(n, ast.ImportFrom) for a in n.names
        }
        if "make_agent" not in bound:
            raise SubmissionError(_no_seed(path.name))
        return
    args = defs[-1].args
    names = [a.arg for a in (*args.posonlyargs, *args.args, *args.kwonlyargs)]
    if SEED_PARAMETER not in names and args.kwarg is None:
        raise SubmissionError(_no_seed(path.name))


def _no_seed(filename: str) -> str:
    return (
        f"agent file {filename} takes no --agent-seed: give it a make_agent(layout, seed=0) "
        "that loads training seed `seed`, as agents/reference/sp.py does"
    )


def load_module(path: Path) -> ModuleType:
    """Import an agent file as a fresh module (its folder goes on sys.path for its own imports)."""
    name = f"ahtbench_submission_{hashlib.sha256(str(path).encode()).hexdigest()[:10]}"
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise SubmissionError(f"agent file {path.name} cannot be imported")
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(path.parent))
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def find_factory(module: ModuleType, filename: str) -> Callable[[str], object]:
    """The `make_agent(layout)` of an agent module, or a factory for its one Agent class.

    Raises:
        SubmissionError: no make_agent and no Agent class, several Agent classes, a make_agent
            that is not callable, or a class whose constructor needs other arguments.
    """
    make = getattr(module, "make_agent", None)
    if make is not None:
        if not callable(make):
            raise SubmissionError(
                f"agent file {filename}: make_agent is a "
                f"{type(make).__name__}, not a function of the layout name"
            )
        return make
    classes = [
        obj
        for obj in vars(module).values()
        if inspect.isclass(obj)
        and obj.__module__ == module.__name__
        and callable(getattr(obj, "reset", None))
        and callable(getattr(obj, "act", None))
    ]
    if not classes:
        raise SubmissionError(
            f"agent file {filename} defines no make_agent(layout) and no Agent "
            f"class (with reset and act methods); {EXAMPLES_HINT}"
        )
    if len(classes) > 1:
        names = ", ".join(sorted(c.__name__ for c in classes))
        raise SubmissionError(
            f"agent file {filename} defines {len(classes)} Agent classes "
            f"({names}); define make_agent(layout) to say which one to play"
        )
    cls = classes[0]
    if not _defines_init(cls):  # e.g. a subclass of the Agent protocol without __init__
        return lambda layout: cls()
    params = [
        p
        for p in inspect.signature(cls).parameters.values()
        if p.default is p.empty and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
    ]
    if len(params) > 1:
        raise SubmissionError(
            f"agent file {filename}: {cls.__name__}() needs arguments "
            f"{[p.name for p in params]}; its constructor may take only the "
            "layout name, or define make_agent(layout)"
        )
    if params:
        return cls
    accepts_layout = any(
        p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD, p.VAR_POSITIONAL)
        for p in inspect.signature(cls).parameters.values()
    )
    return cls if accepts_layout else (lambda layout: cls())


def _defines_init(cls: type) -> bool:
    """Whether a class of the MRO other than object and typing's protocols defines __init__."""
    return any(
        vars(klass).get("__init__", object.__init__) is not object.__init__
        and not getattr(klass, "_is_protocol", False)
        for klass in cls.__mro__
    )


def check_agent(agent: object, filename: str) -> Agent:
    """Raise SubmissionError unless `agent` has callable reset and act methods."""
    missing = [m for m in ("reset", "act") if not callable(getattr(agent, m, None))]
    if missing:
        raise SubmissionError(
            f"agent file {filename}: make_agent returned a "
            f"{type(agent).__name__}, which has no {' or '.join(missing)} method"
        )
    return agent  # type: ignore[return-value]


def load_factory(submission: Submission) -> Callable[[str], Agent]:
    """Import the submission (sandbox process only) and return layout -> checked Agent.

    Exceptions raised by the submission's own code propagate unchanged; the sandbox reports them.
    """
    if submission.kind == "checkpoint":

        def from_checkpoint(layout: str) -> Agent:
            from ahtbench.nets import PolicyAgent

            if submission.layouts and layout not in submission.layouts:
                raise SubmissionError(
                    f"checkpoint {submission.path.name} was trained for "
                    f"{submission.layouts[0]}, not {layout}"
                )
            return PolicyAgent.from_checkpoint(submission.path)

        return from_checkpoint
    if submission.kind == "onnx":

        def from_onnx(layout: str) -> Agent:
            from ahtbench.interop.onnx_agent import OnnxAgent

            return OnnxAgent(submission.path, layout)

        return from_onnx
    module = load_module(submission.path)
    make = find_factory(module, submission.path.name)
    name = submission.path.name
    seed = submission.agent_seed
    if seed is None:
        return lambda layout: check_agent(make(layout), name)
    if make is not getattr(module, "make_agent", None) or not _takes_seed(make):
        raise SubmissionError(_no_seed(name))
    return lambda layout: check_agent(make(layout, **{SEED_PARAMETER: seed}), name)


def _takes_seed(make: Callable) -> bool:
    try:
        params = inspect.signature(make).parameters.values()
    except (TypeError, ValueError):  # no signature to read (a builtin): let the call decide
        return True
    return any(p.name == SEED_PARAMETER or p.kind is p.VAR_KEYWORD for p in params)
