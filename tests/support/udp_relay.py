"""A UDP relay between a real autopilot and the ground station whose wire can be cut: how a
radio link that drops out looks to both ends (both directions dropped, nothing queued)."""

from __future__ import annotations

import select
import socket
import threading
from types import TracebackType

from tests.support.netutil import LOOPBACK


class CuttableUdpRelay:
    """Listens where the autopilot sends (``vehicle_port``) and forwards to the ground
    station's ``udpin`` port; the ground station's answers go back to wherever the autopilot
    last sent from. While ``cut`` is set, every datagram either way is dropped."""

    def __init__(self, vehicle_port: int, gcs_port: int) -> None:
        self.cut = threading.Event()
        self.dropped = 0
        self._stop = threading.Event()
        self._vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._vehicle_side.bind((LOOPBACK, vehicle_port))
        self._gcs_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._gcs_side.bind((LOOPBACK, 0))
        self._gcs = (LOOPBACK, gcs_port)
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        vehicle: tuple[str, int] | None = None
        sockets = [self._vehicle_side, self._gcs_side]
        while not self._stop.is_set():
            ready, _, _ = select.select(sockets, [], [], 0.2)
            for sock in ready:
                data, addr = sock.recvfrom(65536)
                if self.cut.is_set():
                    self.dropped += 1
                elif sock is self._vehicle_side:
                    vehicle = addr
                    self._gcs_side.sendto(data, self._gcs)
                elif vehicle is not None:
                    self._vehicle_side.sendto(data, vehicle)

    def __enter__(self) -> CuttableUdpRelay:
        self._thread.start()
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self._vehicle_side.close()
        self._gcs_side.close()
