"""The virtual-time event loop: loopback traffic is seen at the instant it was sent, CPU work
does not move time, and the in-process demo flies the same with and without CPU load."""

from __future__ import annotations

import asyncio
import sys
import threading
import warnings
from pathlib import Path

import numpy as np
import pytest

from gcs.demo import DemoOptions, fly_demo_method, run_on_virtual_time
from gcs.results.metrics import summarize
from gcs.results.run_directory import RunDirectory
from gcs.scenario.loading import load_scenario
from swarm_base.clock import SimClock
from swarm_base.virtual_time import VirtualTimeLoop

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "missions" / "paper-scenario-1"


class _Recorder(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.seen: list[tuple[bytes, float]] = []

    def datagram_received(self, data: bytes, addr: object) -> None:
        self.seen.append((data, asyncio.get_running_loop().time()))


async def _ping(count: int, period_s: float, work: int) -> tuple[list[float], list[tuple]]:
    """Send ``count`` datagrams over loopback, ``period_s`` apart, doing ``work`` units of CPU
    work before each; return the send times and what the receiver saw when."""
    loop = asyncio.get_running_loop()
    rx, recorder = await loop.create_datagram_endpoint(_Recorder, local_addr=("127.0.0.1", 0))
    port = rx.get_extra_info("sockname")[1]
    tx, _ = await loop.create_datagram_endpoint(
        asyncio.DatagramProtocol, remote_addr=("127.0.0.1", port)
    )
    sent: list[float] = []
    clock = SimClock(4.0, time_source=loop.time)
    try:
        for k in range(count):
            sum(i * i for i in range(work))  # CPU time that must not show up as simulated time
            sent.append(loop.time())
            tx.sendto(b"%d" % k)
            await clock.sleep(period_s * clock.speedup)
        await asyncio.sleep(0)
    finally:
        tx.close()
        rx.close()
    return sent, recorder.seen


@pytest.mark.parametrize("work", [0, 200_000])
def test_loopback_datagrams_arrive_at_the_send_instant_and_work_takes_no_time(work: int) -> None:
    with asyncio.Runner(loop_factory=VirtualTimeLoop) as runner:
        sent, seen = runner.run(_ping(20, 0.01, work))
    assert [d for d, _ in seen] == [b"%d" % k for k in range(20)]
    # every datagram is read before time moves on, whatever the CPU work before it
    assert [t for _, t in seen] == sent
    steps = np.diff(sent)
    assert np.allclose(steps, 0.01, rtol=0, atol=1e-9), steps


def _busy(stop: threading.Event) -> None:
    """CPU load inside the process: competes with the event loop for the interpreter."""
    while not stop.is_set():
        sum(i * i for i in range(10_000))


@pytest.mark.timeout(120)
def test_demo_flight_is_the_same_with_and_without_cpu_load(tmp_path: Path) -> None:
    scenario = load_scenario(PAPER)
    options = DemoOptions(speedup=10.0)

    def flown(name: str) -> dict:
        run_dir = RunDirectory(tmp_path / name)
        result = run_on_virtual_time(fly_demo_method(scenario, "classic", run_dir, options))
        return summarize(result.record)

    quiet = flown("quiet")
    stop = threading.Event()
    hogs = [threading.Thread(target=_busy, args=(stop,), daemon=True) for _ in range(1)]
    # the hog takes the interpreter from the loop every 0.1 ms. At the default 5 ms each of the
    # loop's system calls (which let the interpreter go) waits for the hog's whole slice, and
    # the loaded flight took 220 s instead of ~10 (CI's timeout): slower, not more loaded
    switch = sys.getswitchinterval()
    sys.setswitchinterval(1e-4)
    for h in hogs:
        h.start()
    try:
        loaded = flown("loaded")
    finally:
        stop.set()
        for h in hogs:
            h.join()
        sys.setswitchinterval(switch)
    assert all(v["arrived"] for v in quiet["vehicles"]) and quiet["collisions"] == 0
    for q, ld in zip(quiet["vehicles"], loaded["vehicles"], strict=True):
        for key in ("travel_time_s", "avoids"):
            assert q[key] == ld[key], (q["sysid"], key, q[key], ld[key])
        # a wall-clock leak moves a vehicle by a tick's travel (centimetres). Once (CI of
        # 2026-12-21) one vehicle's distance differed by 2.4e-8 m with times and avoids equal,
        # cause not found and not seen again in 12 loaded runs: such a gap is warned of, so
        # it stays visible, and fails only from 1 um
        gap = abs(q["travel_distance_m"] - ld["travel_distance_m"])
        assert gap < 1e-6, (q["sysid"], q["travel_distance_m"], ld["travel_distance_m"])
        if gap:
            warnings.warn(
                f"vehicle {q['sysid']}: travel distance differs by {gap:.2e} m", stacklevel=1
            )
