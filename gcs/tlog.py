"""MAVLink telemetry log (.tlog): each record is an 8-byte big-endian microsecond UNIX
timestamp followed by one raw MAVLink packet, the format pymavlink and MAVExplorer read.

The writer flushes every record to the OS, so a process killed with SIGKILL leaves a log
that is readable up to the last packet written.
"""

from __future__ import annotations

import struct
import time
from pathlib import Path
from types import TracebackType

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Append raw MAVLink packets (either direction) to a .tlog file."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "ab", buffering=0)  # noqa: SIM115 - lives as long as the run
        self.packets = 0

    def write(self, packet: bytes, t_us: int | None = None) -> None:
        """Log one packet, stamped ``t_us`` (microseconds since the UNIX epoch; now if None)."""
        if t_us is None:
            t_us = int(time.time() * 1e6)
        self._f.write(_STAMP.pack(t_us) + bytes(packet))
        self.packets += 1

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
