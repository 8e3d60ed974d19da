"""The signing timestamp is persisted by the link while it sends, so a flight (``SwarmFlight``,
used by fly/demo) keeps it as well as ``GroundStation`` (upload) does, even if the process is killed
before it closes its links; one state file per key and link id."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest

import gcs.link.transport.link as transport
from gcs.demo import DemoOptions, fly_demo_method
from gcs.link.transport.signing import load_timestamp, state_path_for
from gcs.link.transport.sockets import open_link
from gcs.results.run_directory import RunDirectory
from gcs.scenario.loading import load_scenario
from tests.support.netutil import LOOPBACK, free_udp_port

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "missions" / "paper-scenario-1"
KEY = bytes(range(32))


@pytest.mark.timeout(120)
def test_a_signed_flight_saves_its_timestamps_while_it_flies(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    state = tmp_path / "state"
    monkeypatch.setenv("SWARM_GCS_STATE_DIR", str(state))
    monkeypatch.setattr(transport, "SIGNING_SAVE_PERIOD_S", 0.1)
    scenario = load_scenario(PAPER)
    seen: dict[str, Any] = {}

    async def watch(_emulator: Any, flight: Any) -> None:
        paths = [state_path_for(KEY, ln.link_id) for ln in flight.ctx.links]
        first: list[int] | None = None
        while True:
            values = [load_timestamp(p) for p in paths]
            open_now = all(not ln.closed for ln in flight.ctx.links)
            if first is None and all(values) and open_now:
                first = values
            elif (
                first is not None
                and open_now
                and all(v > f for v, f in zip(values, first, strict=True))
            ):
                seen["first"], seen["later"] = first, values
                seen["live"] = [ln.mav.signing.timestamp for ln in flight.ctx.links]
                return
            await asyncio.sleep(0.05)

    opts = DemoOptions(speedup=10.0, boot_time_s=2.0, signing_key=KEY)
    result = asyncio.run(
        fly_demo_method(
            scenario, "priority", RunDirectory(tmp_path / "run"), opts, on_emulator=watch
        )
    )
    assert result.record is not None
    # every link's file grew while the flight was still running (not only at close) and
    # never ran ahead of what the link had really used
    assert "later" in seen, "the timestamps were not saved during the flight"
    assert len(seen["later"]) == len(scenario.vehicles)
    assert all(s <= live for s, live in zip(seen["later"], seen["live"], strict=True))


def test_state_file_per_key_and_link_and_a_restart_continues_above_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("SWARM_GCS_STATE_DIR", str(tmp_path))
    other = bytes(range(1, 33))

    async def session(key: bytes, link_id: int) -> int:
        link = await open_link(f"udpin:{LOOPBACK}:{free_udp_port()}", link_id, signing_key=key)
        start = link.mav.signing.timestamp
        await link.close()
        return start

    first = asyncio.run(session(KEY, 0))
    saved = load_timestamp(state_path_for(KEY, 0))
    assert saved >= first > 0
    # the saved value is pushed far ahead: a restart must still continue above it
    state_path_for(KEY, 0).write_text(f"{saved + 10**9}\n")
    assert asyncio.run(session(KEY, 0)) > saved + 10**9
    # another key, another link id: their own files, untouched by the first
    assert asyncio.run(session(other, 0)) < saved + 10**9
    asyncio.run(session(KEY, 1))
    names = sorted(p.name for p in tmp_path.iterdir() if p.suffix == ".txt")
    assert len(names) == 3 and all(KEY.hex() not in n for n in names)
