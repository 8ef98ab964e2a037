"""What every sandbox offers on top of its own ``load``, ``reset``, ``send_act``, ``receive_act``
and ``close``: ``act``, an `Agent` view per layout (`SandboxAgent`) and use as a context manager.

Both kinds build on it: the submission process (`ahtbench.sandbox.parent.Sandbox`) and the
``none`` level (`ahtbench.sandbox.in_process.InProcessSandbox`), which so need not import each
other's module.
"""

from __future__ import annotations

import numpy as np


class SandboxBase:
    def prefetch(self, *layouts: str) -> None:
        """Start loading `layouts` without waiting where the sandbox can (a submission process
        can; in-process, loading waits for `load` or `reset`)."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        self.send_act(obs)
        return self.receive_act()

    def obs_buffer(self) -> np.ndarray:
        """The batch the submission reads on `send_act()` without arguments, to write the
        observations into where they are made (it saves copying them); valid until the next
        `reset`."""
        raise NotImplementedError

    def agent(self, layout: str) -> SandboxAgent:
        """The submission's agent for `layout`, as an `Agent`."""
        return SandboxAgent(self, layout)

    def __enter__(self) -> SandboxBase:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass


class SandboxAgent:
    """An `Agent` view of one layout's agent in a sandbox (send_act/receive_act overlap work)."""

    def __init__(self, sandbox: SandboxBase, layout: str) -> None:
        self.sandbox = sandbox
        self.layout = layout

    def reset(self, n_games: int, seed: int) -> None:
        self.sandbox.reset(self.layout, n_games, seed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.sandbox.act(obs)

    def obs_buffer(self) -> np.ndarray:
        """The (B, H, W, 26) uint8 batch the next `send_act()` without arguments hands over."""
        return self.sandbox.obs_buffer()

    def send_act(self, *parts: np.ndarray) -> None:
        self.sandbox.send_act(*parts)

    def receive_act(self) -> np.ndarray:
        return self.sandbox.receive_act()
