"""ahtbench: a benchmark and leaderboard harness for human-AI ad hoc teamwork in Overcooked.

``from ahtbench import Agent`` gives the protocol every player follows (`ahtbench.agent`); an
agent class may subclass it or just define ``reset`` and ``act``.
"""

__version__ = "0.1.0"
__all__ = ["Agent", "__version__"]


def __getattr__(name: str):
    # Lazy, so that `import ahtbench` (the CLI, the sandbox) does not import numpy for it.
    if name == "Agent":
        from ahtbench.agent import Agent

        return Agent
    raise AttributeError(f"module 'ahtbench' has no attribute {name!r}")
