"""``EmulatorThread``: an emulator on a private event loop in a daemon thread, for callers
that do not run asyncio themselves (``Emulator.run_in_thread`` builds one).

It needs only the emulator's ``start``/``stop`` coroutines (``AsyncService``), so this module
does not import ``sim_vehicle_stub.emulator``, which imports it.
"""

from __future__ import annotations

import asyncio
import threading
from typing import Any, Protocol


class AsyncService(Protocol):
    """What the thread runs: ``Emulator`` is one."""

    async def start(self) -> None: ...

    async def stop(self) -> None: ...


class EmulatorThread:
    """An emulator running on a private event loop in a daemon thread."""

    def __init__(self, emulator: AsyncService) -> None:
        self.emulator = emulator
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._main, name="sim-vehicle", daemon=True)

    def start(self) -> None:
        self._thread.start()
        self._ready.wait(30.0)
        if self._error is not None:
            raise self._error

    def _main(self) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self.emulator.start())
        except BaseException as exc:
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        self._loop.run_forever()
        self._loop.run_until_complete(self.emulator.stop())
        self._loop.close()

    def call(self, fn: Any, *args: Any) -> None:
        """Run ``fn(*args)`` on the emulator's loop (for run-time fault controls)."""
        self._loop.call_soon_threadsafe(fn, *args)

    def stop(self) -> None:
        if self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(10.0)

    def __enter__(self) -> EmulatorThread:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
