"""A child Python that answers pickled requests over its standard input and output.

``ChildProcess(module)`` starts ``python -m module`` with this process's import path; the child
runs ``serve(handle)``: each request is unpickled, ``handle(request)`` answers it, and the answer
goes back as ``(True, value)`` or ``(False, exception)``; it ends when its input closes. Work
that must never hold the caller's GIL or its control period (a solve, a smoother window) runs
there. No ``multiprocessing`` start method is used: spawn re-imports the caller's main script,
which breaks every script without a main guard.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from collections.abc import Callable
from typing import Any

BACKGROUND_NICENESS = 10
"""A child that works beside the control loop (its recorder, its tool step) lowers its own
scheduling priority by this much (``os.nice``), so that on a machine with fewer cores than busy
processes the scheduler preempts it, not the loop."""


class ChildProcess:
    """``python -m module`` fed by pickle; ``exchange`` one request at a time (not thread-safe:
    one thread talks to it)."""

    def __init__(self, module: str) -> None:
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
        self.module = module
        self._process = subprocess.Popen([sys.executable, "-m", module], stdin=subprocess.PIPE,
                                         stdout=subprocess.PIPE, env=env)

    @property
    def pid(self) -> int:
        return self._process.pid

    def exchange(self, request: Any) -> Any:
        """Send ``request``, wait for the answer; the child's exception is raised here, a dead
        child is a ``RuntimeError`` naming the module."""
        try:
            pickle.dump(request, self._process.stdin)
            self._process.stdin.flush()
            ok, value = pickle.load(self._process.stdout)
        except (OSError, EOFError, pickle.UnpicklingError) as error:
            raise RuntimeError(f"the child process {self.module} failed: {error!r}") from error
        if not ok:
            raise value
        return value

    def close(self, timeout_s: float = 10.0) -> None:
        """Close its input and wait for it to end (killed after ``timeout_s``)."""
        try:
            self._process.stdin.close()
        except OSError:
            pass
        try:
            self._process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()
        self._process.stdout.close()


def serve(handle: Callable[[Any], Any]) -> None:
    """The child's loop: a pickled request in, ``(True, handle(request))`` or ``(False, error)``
    out, until the input closes."""
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    while True:
        try:
            request = pickle.load(stdin)
        except EOFError:
            return
        try:
            answer = (True, handle(request))
        except Exception as error:  # handed back to the caller, raised there
            answer = (False, error)
        pickle.dump(answer, stdout)
        stdout.flush()
