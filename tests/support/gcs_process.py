"""`gcs fly` as a child process, the way an operator starts it from a shell."""

from __future__ import annotations

import subprocess
import sys
import threading
import time


class GcsProcess:
    """A `gcs fly` child process whose stderr is collected line by line in the background."""

    def __init__(self, args: list[str]) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "gcs", "fly", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, text: str, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(text in ln for ln in self.lines):
                return
            if self.proc.poll() is not None:
                break
            time.sleep(0.02)
        raise AssertionError(f"never saw {text!r}; stderr so far: {self.lines}")

    def finish(self, timeout_s: float = 60.0) -> int:
        rc = self.proc.wait(timeout_s)
        self._reader.join(5.0)
        return rc
