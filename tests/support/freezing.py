"""Freezing a child process (SIGSTOP, then SIGCONT): how a loaded or suspended machine looks to
the vehicles. Shared by the stall tests; POSIX only."""

from __future__ import annotations

import signal
import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager


def freeze_for(proc: subprocess.Popen[str], seconds: float) -> None:
    """Stop ``proc`` for ``seconds`` of wall time, then let it go on."""
    proc.send_signal(signal.SIGSTOP)
    time.sleep(seconds)
    proc.send_signal(signal.SIGCONT)


@contextmanager
def never_left_frozen(proc: subprocess.Popen[str]) -> Iterator[None]:
    """On the way out (a failed assert included), a child still running is woken and killed,
    so no stopped process outlives the test."""
    try:
        yield
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGCONT)
            proc.kill()
            proc.wait()
