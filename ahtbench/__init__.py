"""ahtbench: a benchmark and leaderboard harness for human-AI ad hoc teamwork in Overcooked.

``from ahtbench import Agent`` gives the protocol every player follows (`ahtbench.agent`); an
agent class may subclass it or just define ``reset`` and ``act``.
"""

# Results are stored per version (`ahtbench.store`), so bump it whenever the numbers an
# evaluation gives may change. 0.2.0: one batch per layout (`ahtbench.evaluate.layout_batch`);
# a submission drawing from one random stream over its batch gets other draws than pair by pair.
__version__ = "0.2.0"
__all__ = ["Agent", "__version__"]


def __getattr__(name: str):
    # Lazy, so that `import ahtbench` (the CLI, the sandbox) does not import numpy for it.
    if name == "Agent":
        from ahtbench.agent import Agent

        return Agent
    raise AttributeError(f"module 'ahtbench' has no attribute {name!r}")
