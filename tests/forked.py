"""Processes killed with SIGKILL at random moments, many times, without starting an interpreter
(and importing the library) for each: one parent process runs the test's code once (its
imports), then forks a child per kill that runs the code's ``child()`` until it is killed. The
kills are real: a SIGKILL of a process in the middle of whatever ``child()`` does."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["forking"]

REPO = Path(__file__).resolve().parents[1]

_PARENT = textwrap.dedent(
    """
    import os, sys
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
        env={**os.environ, "PYTHONPATH": str(REPO)},
        text=True,
    )
    stdin, stdout = parent.stdin, parent.stdout
    assert stdin is not None and stdout is not None

    def kill_after(delay: float) -> None:
        stdin.write("fork\n")
        stdin.flush()
        head, pid = stdout.readline().split()
        assert head == "pid", head
        stdout.readline()  # its first unit of work is done
        time.sleep(delay)
        os.kill(int(pid), signal.SIGKILL)
        # what it printed before it died, then its parent's word that it did
        while not (line := stdout.readline()).startswith("killed"):
            assert line.strip(), "the parent process ended"
        assert line.split()[1] == str(int(signal.SIGKILL)), line

    try:
        yield kill_after
    finally:
        stdin.close()
        parent.wait(30)
        stdout.close()
    assert parent.returncode == 0, parent.returncode
