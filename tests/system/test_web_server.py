"""The map server on loopback without a browser: control refused without the token (403) and
taken with it (the flight's own stop path, logged), loopback-only Host names, frames over the
WebSocket; and `gcs demo --web` pushing whole-swarm frames to a plain WebSocket client."""

from __future__ import annotations

import asyncio
import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import aiohttp
import numpy as np
import pytest

from gcs.swarm.frame import FlightFrame
from gcs.web.access import WebAddress
from gcs.web.server import MapServer
from tests.support.netutil import free_tcp_port

ROOT = Path(__file__).resolve().parents[2]


class FakeFlight:
    method = "priority"

    def __init__(self) -> None:
        self.stopping = False
        self.calls: list[tuple[str, Any]] = []
        self.notes: list[str] = []

    def request_stop(self, then: str | None = None) -> None:
        self.calls.append(("stop", then))

    def request_priority_reload(self) -> None:
        self.calls.append(("reload", None))

    def note(self, text: str) -> None:
        self.notes.append(text)


class FakeLive:
    def __init__(self) -> None:
        self.flight = FakeFlight()
        self.generation = 1
        self.scene = {"k": "scene", "name": "fake", "methods": ["priority"], "vehicles": []}

    def frame(self) -> FlightFrame:
        n = 3
        return FlightFrame(
            t=1.0,
            p=np.arange(9.0).reshape(3, 3),
            v=np.zeros((n, 3)),
            phase=["flying"] * n,
            mode=["OFFBOARD"] * n,
            battery=np.full(n, 50.0),
            link_pct=np.full(n, 100.0),
            armed=np.ones(n, dtype=bool),
            order=np.arange(n),
            yields=np.array([[2, 0]]),
            method="priority",
        )

    def vehicle_row(self, sysid: int) -> dict[str, Any] | None:
        return {"sysid": sysid, "avoids": 3} if sysid == 1 else None


async def _serve(tmp_path: Path, token: str | None) -> tuple[MapServer, FakeLive]:
    live = FakeLive()
    server = MapServer(
        WebAddress("127.0.0.1", 0),
        live=live,  # type: ignore[arg-type]
        token=token,
        log_path=tmp_path / "web-control.log",
        push_hz=20.0,
    )
    await server.start()
    return server, live


def test_control_needs_the_token(tmp_path: Path) -> None:
    async def go() -> None:
        server, live = await _serve(tmp_path, "s3cret-token")
        url = server.url.rstrip("/")
        try:
            async with aiohttp.ClientSession() as http:
                async with http.post(f"{url}/api/control/hold") as r:
                    assert r.status == 403
                async with http.post(
                    f"{url}/api/control/hold", headers={"X-GCS-Token": "s3cret-tokeX"}
                ) as r:
                    assert r.status == 403
                assert live.flight.calls == []  # nothing reached the flight
                ok = {"X-GCS-Token": "s3cret-token"}
                async with http.post(f"{url}/api/control/hold", headers=ok) as r:
                    assert r.status == 200 and (await r.json())["ok"]
                async with http.post(f"{url}/api/control/land", headers=ok) as r:
                    assert r.status == 200
                async with http.post(f"{url}/api/control/reload", headers=ok) as r:
                    assert r.status == 200
                async with http.post(f"{url}/api/control/selfdestruct", headers=ok) as r:
                    assert r.status == 404
                live.flight.stopping = True  # the flight has ended: nothing to command
                async with http.post(f"{url}/api/control/hold", headers=ok) as r:
                    assert r.status == 409
        finally:
            await server.close()
        assert live.flight.calls == [("stop", "hold"), ("stop", "land"), ("reload", None)]
        assert any("hold-all" in n for n in live.flight.notes)

    asyncio.run(go())
    lines = [json.loads(x) for x in (tmp_path / "web-control.log").read_text().splitlines()]
    assert [x["outcome"].split(":")[0] for x in lines] == [
        "refused",
        "refused",
        "accepted",
        "accepted",
        "accepted",
        "refused",
        "refused",
    ]
    assert all(x["peer"] == "127.0.0.1" for x in lines)


def test_control_off_refuses_everything(tmp_path: Path) -> None:
    async def go() -> None:
        server, live = await _serve(tmp_path, None)
        try:
            async with (
                aiohttp.ClientSession() as http,
                http.post(f"{server.url}api/control/hold", headers={"X-GCS-Token": ""}) as r,
            ):
                assert r.status == 403
                assert "off" in (await r.json())["error"]
        finally:
            await server.close()
        assert live.flight.calls == []

    asyncio.run(go())


def test_frames_over_the_websocket_and_loopback_host_only(tmp_path: Path) -> None:
    async def go() -> None:
        server, _ = await _serve(tmp_path, None)
        try:
            async with aiohttp.ClientSession() as http:
                async with http.get(server.url) as r:
                    assert r.status == 200 and "app.js" in await r.text()
                async with http.get(f"{server.url}static/app.js") as r:
                    assert r.status == 200
                async with http.get(f"{server.url}static/../access.py") as r:
                    assert r.status == 404
                async with http.get(server.url, headers={"Host": "evil.example:80"}) as r:
                    assert r.status == 403  # a rebound DNS name does not reach the page
                async with http.get(f"{server.url}api/vehicle/1") as r:
                    assert (await r.json())["avoids"] == 3
                async with http.get(
                    f"{server.url}ws", headers={"Origin": "http://evil.example"}
                ) as r:
                    assert r.status == 403  # no cross-site WebSocket
                async with http.ws_connect(f"{server.url}ws") as ws:
                    first = json.loads((await ws.receive(timeout=10)).data)
                    second = json.loads((await ws.receive(timeout=10)).data)
                assert first["k"] == "scene" and second["k"] == "f"
                assert second["y"] == [2, 0] and len(second["ph"]) == 3
        finally:
            await server.close()

    asyncio.run(go())


@pytest.mark.timeout(180)
def test_demo_pushes_the_whole_swarm_over_a_websocket(tmp_path: Path) -> None:
    """No browser needed: the CLI's map feeds a plain WebSocket client during a real demo."""
    port = free_tcp_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs", "demo", "--method", "priority", "--speedup", "10",
         "--web", f"127.0.0.1:{port}", "--out", str(tmp_path / "run"), "--json"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    assert proc.stderr is not None
    for line in proc.stderr:
        if "web map" in line:
            break
    url = re.search(r"http://\S+", line)
    assert url, line

    async def listen() -> list[dict[str, Any]]:
        got = []
        async with aiohttp.ClientSession() as http, http.ws_connect(f"{url.group(0)}ws") as ws:
            async for msg in ws:
                got.append(json.loads(msg.data))
        return got

    messages = asyncio.run(listen())
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    frames = [m for m in messages if m["k"] == "f"]
    assert messages[0]["k"] == "scene" and len(messages[0]["vehicles"]) == 5
    assert len(frames) > 10 and all(len(f["ph"]) == 5 for f in frames)
    assert any(f["y"] for f in frames), "no yield pair was pushed during the paper's conflicts"
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    ends = {e["sysid"]: e["position_m"] for e in summary["flights"]["priority"]["end_states"]}
    last = frames[-1]
    for i, v in enumerate(messages[0]["vehicles"]):
        xy = np.array(last["p"][3 * i : 3 * i + 2]) / 100.0
        assert np.allclose(xy, ends[v["sysid"]][:2], atol=0.05), (v["sysid"], xy)


@pytest.mark.timeout(180)
def test_fly_serves_the_map_too(tmp_path: Path) -> None:
    """`gcs fly --web`: the same map on a real flight's loop (emulator on a thread here)."""
    from gcs.demo import emulator_setups
    from gcs.scenario.loading import load_scenario
    from sim_vehicle_stub.emulator import Emulator
    from swarm_base.clock import SimClock
    from tests.support.netutil import free_port_block

    scenario_dir = ROOT / "missions" / "paper-scenario-1"
    scenario = load_scenario(scenario_dir)
    n = len(scenario.vehicles)
    base = free_port_block(n, "udp")
    speedup = 4.0
    emu = Emulator(
        emulator_setups(scenario),
        flavour="px4",
        transport="udp",
        base_port=base,
        clock=SimClock(speedup),
        boot_time_s=1.0,
        ref=(scenario.origin.lat_deg, scenario.origin.lon_deg, scenario.origin.alt_m),
    )
    runner = emu.run_in_thread()
    port = free_tcp_port()
    connect = [a for k in range(n) for a in ("--connect", f"udpin:127.0.0.1:{base + k}")]
    try:
        proc = subprocess.Popen(
            [sys.executable, "-m", "gcs", "fly", str(scenario_dir), *connect,
             "--speedup", str(speedup), "--web", str(port), "--out", str(tmp_path / "run"),
             "--json"],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        assert proc.stderr is not None
        for line in proc.stderr:
            if "web map" in line:
                break
        assert f"http://127.0.0.1:{port}/" in line, line  # the default host is loopback

        async def listen() -> list[dict[str, Any]]:
            async with (
                aiohttp.ClientSession() as http,
                http.ws_connect(f"http://127.0.0.1:{port}/ws") as ws,
            ):
                return [json.loads(msg.data) async for msg in ws]

        messages = asyncio.run(listen())
        _, err = proc.communicate(timeout=120)
    finally:
        runner.stop()
    assert proc.returncode == 0, err
    frames = [m for m in messages if m["k"] == "f"]
    assert messages[0]["k"] == "scene" and len(messages[0]["vehicles"]) == n
    assert any(set(f["phs"]) == {"flying"} for f in frames)
    assert frames[-1]["m"] == "priority"
