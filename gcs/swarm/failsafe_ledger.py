"""Failsafe parameters this ground station changed and has not put back yet, kept on disk.

Why: bring-up sets each vehicle's ground-station-loss failsafe to land, and the end of a flight
puts the old values back. A ground station that is killed (SIGKILL, a power cut) never reaches
its end, so the vehicles keep the flight values. The ledger remembers, per vehicle, what they
had before; the next flight of the same vehicle that finds a parameter still at the value the
ledger says was set restores the value from before, instead of taking the flight value for the
vehicle's own. An entry goes once the values are back.

Bring-up of hundreds of vehicles records them within a second or two; one file rewrite each
(the whole file, under the lock, on the event loop) grew as N squared and stalled the control
loop for seconds at 1000 vehicles. ``begin`` therefore joins the vehicles that reach it within
``BATCH_WINDOW_S`` into one locked read-modify-write, and each caller goes on only once the
write that holds its record is done: the record is still on disk before its vehicle's
parameters change. ``restored_many`` puts back a whole swarm's entries in one write.
"""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import json
import os
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

from gcs.link.transport.signing import default_state_dir

LEDGER_FILE = "failsafe-ledger.json"
#: how long the first ``begin`` waits for others to share its file write (bring-up takes
#: seconds per vehicle; this is what it adds)
BATCH_WINDOW_S = 0.05

#: name -> (value, MAV_PARAM_TYPE), as ParamRead gives them and ParamWrite takes them
Params = dict[str, tuple[float, int]]


class FailsafeLedger:
    """A small JSON file of {"FLAVOUR:SYSID": {"before": {...}, "set_to": {...}}}."""

    def __init__(self, path: str | Path | None = None) -> None:
        self.path = Path(path) if path is not None else default_state_dir() / LEDGER_FILE
        #: why the file could not be used (a flight goes on without it; None: fine)
        self.trouble: str | None = None
        #: ``begin`` calls waiting for the next shared write: (work on the data, its future)
        self._pending: list[tuple[Callable[[dict[str, Any]], Any], asyncio.Future[Any]]] = []
        self._flush: asyncio.TimerHandle | None = None

    @staticmethod
    def _key(flavour: str, sysid: int) -> str:
        return f"{flavour}:{sysid}"

    @contextlib.contextmanager
    def _locked(self, write: bool = True) -> Iterator[dict[str, Any]]:
        """The ledger's contents under an exclusive lock (two ground stations may share it);
        whatever the block leaves in the dict is written back atomically. A file that cannot
        be used (read-only home, disk full) gives an empty ledger and says why in ``trouble``:
        the flight's own restore at its end does not depend on it."""
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            lock = open(self.path.with_suffix(".lock"), "a")  # noqa: SIM115 (the with below)
        except OSError as exc:
            self.trouble = f"{self.path}: {exc.strerror or exc}"
            yield {}
            return
        with lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            try:
                data = json.loads(self.path.read_text(encoding="utf-8"))
                if not isinstance(data, dict):
                    data = {}
            except (OSError, ValueError):
                data = {}  # none yet, or unreadable: start afresh (it only ever helps)
            yield data
            if not write:
                return
            tmp = self.path.with_suffix(f".{os.getpid()}.tmp")
            try:
                tmp.write_text(json.dumps(data, indent=1, sort_keys=True), encoding="utf-8")
                os.replace(tmp, self.path)
            except OSError as exc:
                self.trouble = f"{self.path}: {exc.strerror or exc}"

    def left_over(self, flavour: str, sysid: int, now: Mapping[str, float]) -> Params:
        """Parameters an earlier flight set and did not restore: those whose value ``now``
        is still what it set them to, with the value they had before it."""
        with self._locked(write=False) as data:
            return self._left_in(data, flavour, sysid, now)

    def record(self, flavour: str, sysid: int, before: Params, set_to: Mapping[str, float]) -> None:
        """Before the flight: what the vehicle's parameters were, and what they are now set to."""
        with self._locked() as data:
            self._put(data, flavour, sysid, before, set_to)

    async def begin(
        self,
        flavour: str,
        sysid: int,
        now: Mapping[str, float],
        changed: Params,
        set_to: Mapping[str, float],
    ) -> Params:
        """At bring-up, under one lock: what an earlier flight left (``left_over``), and this
        flight's record of the values from before (``changed``, what it is about to change,
        plus those left). Returns the left ones once the record is written (shared with the
        other vehicles that reach this within ``BATCH_WINDOW_S``)."""

        def work(data: dict[str, Any]) -> Params:
            left = self._left_in(data, flavour, sysid, now)
            self._put(data, flavour, sysid, {**changed, **left}, set_to)
            return left

        loop = asyncio.get_running_loop()
        done: asyncio.Future[Params] = loop.create_future()
        self._pending.append((work, done))
        if self._flush is None:
            self._flush = loop.call_later(BATCH_WINDOW_S, self._write_pending)
        return await done

    def _write_pending(self) -> None:
        """One locked read-modify-write for every waiting ``begin``; then each goes on."""
        self._flush = None
        pending, self._pending = self._pending, []
        results: list[tuple[asyncio.Future[Any], Any, Exception | None]] = []
        with self._locked() as data:
            for work, done in pending:
                try:
                    results.append((done, work(data), None))
                except Exception as exc:  # one bad entry must not lose the others' records
                    results.append((done, None, exc))
        for done, value, error in results:
            if done.done():
                continue  # its bring-up was cancelled meanwhile
            if error is not None:
                done.set_exception(error)
            else:
                done.set_result(value)

    def _left_in(
        self, data: dict[str, Any], flavour: str, sysid: int, now: Mapping[str, float]
    ) -> Params:
        entry = data.get(self._key(flavour, sysid)) or {}
        before, set_to = entry.get("before", {}), entry.get("set_to", {})
        return {
            name: (float(v), int(t))
            for name, (v, t) in before.items()
            if name in now and name in set_to and now[name] == set_to[name]
        }

    def _put(
        self,
        data: dict[str, Any],
        flavour: str,
        sysid: int,
        before: Params,
        set_to: Mapping[str, float],
    ) -> None:
        if before:
            data[self._key(flavour, sysid)] = {
                "before": {k: [v, t] for k, (v, t) in before.items()},
                "set_to": {k: set_to[k] for k in before},
                "pid": os.getpid(),
                "since": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            }
        else:
            data.pop(self._key(flavour, sysid), None)

    def restored(self, flavour: str, sysid: int, names: list[str]) -> None:
        """These parameters are back: forget them (and the vehicle once none is left)."""
        self.restored_many([(flavour, sysid, names)])

    def restored_many(self, back: Iterable[tuple[str, int, list[str]]]) -> None:
        """``restored`` for many vehicles, (flavour, sysid, names) each, in one write."""
        with self._locked() as data:
            for flavour, sysid, names in back:
                key = self._key(flavour, sysid)
                entry = data.get(key)
                if entry is None:
                    continue
                for name in names:
                    entry.get("before", {}).pop(name, None)
                    entry.get("set_to", {}).pop(name, None)
                if not entry.get("before"):
                    data.pop(key, None)
