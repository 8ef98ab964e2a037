"""ahtbench: a benchmark and leaderboard harness for human-AI ad hoc teamwork in Overcooked."""

__version__ = "0.1.0"
