"""The wire between evaluator and submission process: tagged messages on a pipe, batches in memory.

The two processes share one memory file (a memfd) holding the observation batch and, after it, the
action batch; per step they exchange one byte each way over a pipe: ``A`` (act) from the parent,
``K`` (actions written) from the child. ``J`` carries a JSON control message, ``E`` an error line
and ``F`` the loader's own refusal (already a full sentence); those three carry a 4-byte length and
a body. File descriptors cross every isolation level unchanged, so the channel does too.
"""

from __future__ import annotations

import os
import select
import struct
import tempfile
import time

import numpy as np

ACT, OK, JSON, ERROR, REFUSED = b"A", b"K", b"J", b"E", b"F"
WITH_BODY = (JSON, ERROR, REFUSED)  # tag + 4-byte length + body; A and K are one byte
MAX_BODY = 1 << 20
ALIGN = 64


class ChannelClosed(Exception):
    """The other end of the pipe is gone."""


def write(fd: int, tag: bytes, body: bytes = b"") -> None:
    data = tag + struct.pack("<I", len(body)) + body if tag in WITH_BODY else tag
    while data:
        data = data[os.write(fd, data) :]


def _read_exact(
    fd: int, n: int, poller: select.poll | None = None, deadline: float | None = None
) -> bytes | None:
    """n bytes from fd; None if the deadline passes first. Raises ChannelClosed on EOF."""
    out = b""
    while len(out) < n:
        if poller is not None:
            left = max(0.0, deadline - time.perf_counter())
            if not poller.poll(left * 1000):
                return None
        chunk = os.read(fd, n - len(out))
        if not chunk:
            raise ChannelClosed
        out += chunk
    return out


def read_message(
    fd: int, poller: select.poll | None = None, deadline: float | None = None
) -> tuple[bytes, bytes] | None:
    """(tag, body) of the next message; None on timeout. Raises ChannelClosed on EOF."""
    tag = _read_exact(fd, 1, poller, deadline)
    if tag is None or tag not in WITH_BODY:
        return None if tag is None else (tag, b"")
    header = _read_exact(fd, 4, poller, deadline)
    if header is None:
        return None
    (size,) = struct.unpack("<I", header)
    if size > MAX_BODY:
        raise ChannelClosed
    body = _read_exact(fd, size, poller, deadline)
    return None if body is None else (tag, body)


def action_offset(n_games: int, shape: tuple[int, ...]) -> int:
    """Byte offset of the (B,) int64 action batch after the (B, *shape) uint8 observations."""
    obs_bytes = n_games * int(np.prod(shape))
    return -(-obs_bytes // ALIGN) * ALIGN


def memory_file() -> int:
    """A file descriptor of anonymous shared memory (memfd where the OS has it)."""
    if hasattr(os, "memfd_create"):
        return os.memfd_create("ahtbench-sandbox")
    fd, name = tempfile.mkstemp(prefix="ahtbench-sandbox-")
    os.unlink(name)
    return fd
