"""Each vehicle's local frame is its own (from its EKF origin, with HOME_POSITION placing home in
it); GLOBAL_POSITION_INT tells the vehicles apart.

Also: the shared-UDP transport (all vehicles on one socket, as behind a router), scenario
placement, and the emulator's projection agreeing with the ground station's ``gcs.frames``.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from gcs.frames import Origin
from sim_vehicle_stub import Emulator, grid_setups, load_scenario_vehicles
from sim_vehicle_stub.geo import enu_to_geodetic, geodetic_to_enu
from tests.support.emulator_client import connect, recv, wait_peer
from tests.support.netutil import free_udp_port

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "missions" / "paper-scenario-1"


def _collect(conn, msg_type: str, sysids: set[int], timeout: float) -> dict[int, object]:
    seen: dict[int, object] = {}
    for _ in range(int(timeout / 0.05)):
        msg = recv(conn, msg_type, 0.05)
        if msg is not None and msg.get_srcSystem() in sysids:
            seen[msg.get_srcSystem()] = msg
        if len(seen) == len(sysids):
            break
    return seen


@pytest.mark.timeout(30)
def test_local_position_starts_at_own_home_global_positions_distinct() -> None:
    port = free_udp_port()
    setups = grid_setups(4, spacing_m=10.0, sysid_base=11)
    emu = Emulator(setups, transport="shared-udp", base_port=port, boot_time_s=0.0)
    sysids = {s.sysid for s in setups}
    with emu.run_in_thread():
        conn = connect(f"udpin:127.0.0.1:{port}")  # one socket hears every vehicle
        local = _collect(conn, "LOCAL_POSITION_NED", sysids, 5.0)
        glob = _collect(conn, "GLOBAL_POSITION_INT", sysids, 5.0)
        homes = _collect(conn, "HOME_POSITION", sysids, 5.0)
        assert set(local) == sysids and set(glob) == sysids and set(homes) == sysids
        for s, msg in local.items():
            # as on PX4 SITL, the local frame starts at the EKF's origin, ~1.6 m above home,
            # and HOME_POSITION says where home is in it; the estimate reads 0.155 m low
            h = homes[s]
            assert 1.0 < h.z < 2.2 and math.hypot(h.x, h.y) > 0.05
            assert math.hypot(msg.x - h.x, msg.y - h.y) < 0.01
            assert abs(msg.z - h.z - 0.155) < 0.01
            assert abs(glob[s].relative_alt + 155) <= 1
        origin = Origin(setups[0].lat_deg, setups[0].lon_deg, setups[0].alt_m)
        where = {
            s: origin.to_enu(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3) for s, m in glob.items()
        }
        for a, b in itertools.combinations(sorted(where), 2):
            assert np.linalg.norm(where[a][:2] - where[b][:2]) > 9.0  # 10 m grid
        assert np.allclose(where[12], [10.0, 0.0, -0.155], atol=0.05)
        # a command addressed to one sysid on the shared link reaches only that vehicle
        assert wait_peer(conn)
        conn.mav.command_long_send(13, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = recv(conn, "COMMAND_ACK", 3.0, sysid=13)
        assert ack is not None and ack.result == 0
        assert [emu.state(s).armed for s in sorted(sysids)] == [False, False, True, False]
        conn.close()


@pytest.mark.timeout(30)
def test_scenario_places_vehicles_at_their_starts_with_their_battery() -> None:
    origin, setups = load_scenario_vehicles(SCENARIO)
    port = free_udp_port()
    emu = Emulator(
        setups,
        transport="shared-udp",
        base_port=port,
        boot_time_s=0.0,
        ref=origin,
        estimate_noise=False,  # placement itself, without the estimate's altitude bias
    )
    with emu.run_in_thread():
        conn = connect(f"udpin:127.0.0.1:{port}")
        sysids = {s.sysid for s in setups}
        glob = _collect(conn, "GLOBAL_POSITION_INT", sysids, 5.0)
        batt = _collect(conn, "BATTERY_STATUS", sysids, 5.0)
        conn.close()
    spec = tomllib.loads((SCENARIO / "scenario.toml").read_text())
    o = Origin(**spec["origin"])
    for v in spec["vehicles"]:
        msg = glob[v["sysid"]]
        enu = o.to_enu(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
        assert enu[0] == pytest.approx(v["start"][0], abs=0.05)
        assert enu[1] == pytest.approx(v["start"][1], abs=0.05)
        assert enu[2] == pytest.approx(0.0, abs=0.01)  # on the ground below its start
        assert batt[v["sysid"]].battery_remaining == int(v["battery_pct"])


def test_projection_round_trip_and_agrees_with_gcs_frames() -> None:
    ref = (47.397742, 8.545594, 488.0)
    rng = np.random.default_rng(5)
    enu = rng.uniform(-3000.0, 3000.0, size=(200, 3))
    lat, lon, alt = enu_to_geodetic(*ref, enu)
    back = geodetic_to_enu(*ref, lat, lon, alt)
    assert np.allclose(back, enu, atol=1e-6)
    gcs_enu = Origin(*ref).to_enu(lat, lon, alt)
    assert np.allclose(gcs_enu, enu, atol=1e-6)
    # 1 km north is 1 km along the sphere's meridian
    lat1, _, _ = enu_to_geodetic(*ref, np.array([0.0, 1000.0, 0.0]))
    assert float(lat1) - ref[0] == pytest.approx(math.degrees(1000.0 / 6_371_000.0), rel=1e-9)


@pytest.mark.timeout(30)
@pytest.mark.parametrize("coalesce", [False, True])
def test_a_coalescing_shared_link_puts_several_vehicles_in_one_datagram(coalesce: bool) -> None:
    """With ``coalesce`` the vehicles of a shared link share datagrams (a batching router);
    without it, each datagram carries one vehicle's packets. Every packet stays whole."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    from tests.support.netutil import udp_socket_on_loopback

    sock = udp_socket_on_loopback(0.2)  # the ground station's end of the link
    port = sock.getsockname()[1]
    emu = Emulator(grid_setups(6, sysid_base=1), transport="shared-udp", base_port=port,
                   boot_time_s=0.0, coalesce=coalesce)  # fmt: skip
    senders_per_datagram = []
    with emu.run_in_thread():
        for _ in range(200):
            try:
                data, _ = sock.recvfrom(65536)
            except TimeoutError:
                continue
            parser = mavlink.MAVLink(None)
            msgs = parser.parse_buffer(data) or []
            assert msgs and parser.buf_len() == 0  # whole packets only
            assert all(m.get_type() != "BAD_DATA" for m in msgs)
            senders_per_datagram.append(len({m.get_srcSystem() for m in msgs}))
    sock.close()
    assert len(senders_per_datagram) > 20
    assert (max(senders_per_datagram) > 1) is coalesce, senders_per_datagram
