"""The local backend's worker pool: its processes end with the process that started it, even one
killed with SIGKILL (they would otherwise wait for work forever, each with its sandbox)."""

import subprocess
import sys
import textwrap
import time
from pathlib import Path

PARENT = textwrap.dedent(
    """
    import os, time
    from ahtbench.backends.local import LocalBackend

    def pid():
        return os.getpid()

    if __name__ == "__main__":
        backend = LocalBackend(2)
        print(backend.submit(pid).result(), flush=True)
        time.sleep(600)
    """
)


def _running(pid: int) -> bool:
    """Whether `pid` is a live process (a zombie waiting to be reaped is not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def test_pool_workers_end_when_their_parent_is_killed(tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        worker = int(proc.stdout.readline())
        assert _running(worker)
    finally:
        proc.kill()
        proc.wait()
    deadline = time.monotonic() + 60  # a bound on waiting, not a speed check
    while _running(worker) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _running(worker)


def _worker_pid_then_sleep(seconds: float) -> int:
    import os

    time.sleep(seconds)
    return os.getpid()


def test_terminate_stops_a_busy_worker_at_once():
    from ahtbench.backends.local import LocalBackend

    backend = LocalBackend(1)
    pid = backend.submit(_worker_pid_then_sleep, 0).result()
    busy = backend.submit(_worker_pid_then_sleep, 600)
    backend.terminate()  # close() would wait the 600 s out
    assert not _running(pid), busy
