"""Processes killed with SIGKILL at random moments, many times, without starting an interpreter
(and importing the library) for each: one parent process runs the test's code once (its
imports), then forks a child per kill that runs the code's ``child()`` until it is killed. The
kills are real: a SIGKILL of a process in the middle of whatever ``child()`` does."""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["forking"]

REPO = Path(__file__).resolve().parents[1]

_PARENT = textwrap.dedent(
    """
    import os, sys
    # one write(2) per line (atomic on a pipe), whatever PYTHONUNBUFFERED says: unbuffered, a
    # print is several writes, and a child killed between two left half a line that the next
    # line ("killed 9") was appended to
    sys.stdout = open(1, "w", buffering=1, closefd=False)
    exec(sys.argv[1])  # the test's code: its imports, and child()
    for _ in sys.stdin:  # a child per line
        pid = os.fork()
        if pid == 0:
            try:
                child()
            finally:
                os._exit(1)  # an error: never back into this loop
        print("pid", pid, flush=True)
        _, status = os.waitpid(pid, 0)
        print("killed", os.WIFSIGNALED(status) and os.WTERMSIG(status), flush=True)
    """
)


LINE_TIMEOUT = 60.0
"""Seconds to wait for a line of the fork server: past it the test fails with the state of the
processes (``/proc/<pid>/status``) instead of hanging until pytest's timeout."""


def _state(pid: int) -> str:
    """A process's state and wait channel, from /proc (or why it has none)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        wchan = Path(f"/proc/{pid}/wchan").read_text().strip() or "-"
    except OSError as exc:
        return f"pid {pid}: {exc.strerror}"
    state = next(
        (x.split(":", 1)[1].strip() for x in status.splitlines() if x.startswith("State:")), "?"
    )
    return f"pid {pid}: {state}, waiting in {wchan}"


@contextmanager
def forking(code: str, *args: str) -> Iterator[Callable[[float], None]]:
    """A parent process running ``code`` (which defines ``child()``: it prints a line after
    each unit of work, forever; ``sys.argv[2:]`` are ``args``). Yields ``kill_after(delay)``:
    fork a child, wait for its first line, sleep ``delay`` seconds, SIGKILL it, and return
    once its parent has reaped it (asserting that the SIGKILL is what ended it)."""
    parent = subprocess.Popen(
        [sys.executable, "-c", _PARENT, code, *args],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        env={
            **{k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"},
            "PYTHONPATH": str(REPO),
        },
        text=True,
    )
    stdin, stdout = parent.stdin, parent.stdout
    assert stdin is not None and stdout is not None
    # the parent's lines, read on a thread so that a wait for one has a deadline
    lines: queue.Queue[str] = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(x) for x in stdout], daemon=True)
    reader.start()

    def next_line(what: str, pids: list[int]) -> str:
        try:
            return lines.get(timeout=LINE_TIMEOUT)
        except queue.Empty:
            raise AssertionError(
                f"no line from the fork server in {LINE_TIMEOUT:g} s waiting for {what}; "
                + "; ".join(_state(p) for p in pids)
            ) from None

    def kill_after(delay: float) -> None:
        stdin.write("fork\n")
        stdin.flush()
        head, pid = next_line("a child's pid", [parent.pid]).split()
        assert head == "pid", head
        watch = [parent.pid, int(pid)]
        next_line("the child's first unit of work", watch)
        time.sleep(delay)
        os.kill(int(pid), signal.SIGKILL)
        # what it printed before it died, then its parent's word that it did
        # (the word ends its line: a line the child was killed in the middle of comes first)
        while "killed " not in (line := next_line("the parent's word of the kill", watch)):
            assert line.strip(), "the parent process ended"
        assert line.split("killed ")[-1].split() == [str(int(signal.SIGKILL))], line

    try:
        yield kill_after
    finally:
        stdin.close()
        try:
            parent.wait(30)
        except subprocess.TimeoutExpired:  # stuck (a failure is on its way up): end it
            parent.kill()
            parent.wait(10)
        reader.join(30)
        stdout.close()
    assert parent.returncode == 0, parent.returncode
