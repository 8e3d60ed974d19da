"""Give a vehicle its MAVLink 2 signing key through SETUP_SIGNING, and make sure it took it.

ArduPilot (``GCS_MAVLINK::handle_setup_signing``) stores the key and the initial timestamp,
then signs on every link and requires signed packets on all of them except its first serial
port (SERIAL0, assumed to be a trusted USB cable; RADIO_STATUS is accepted unsigned anywhere).
It refuses the message while armed, and sends no acknowledgement: the only proof the key took
is the vehicle's packets arriving signed with it. So ``setup_signing_on_link`` sends
SETUP_SIGNING, switches the link to signing with the same key, and waits until packets from the
vehicle pass our signature check, resending now and then in case one was lost.

From Python: ``await setup_signing(station, vehicle, key)`` on a ``GroundStation``, or
``await setup_signing_on_link(link, sysid, key)`` on any open ``Link`` (e.g. those a
``SwarmFlight`` flies over), or ``await provision(url, key)`` which opens and closes its own
connection. ``gcs signing setup`` is the command-line form.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.session.station import GroundStation
from gcs.link.session.station_errors import NoVehicleError
from gcs.link.session.vehicle_state import Vehicle
from gcs.link.transport.link import Link
from gcs.link.transport.signing import KEY_LEN, key_fingerprint, timestamp_now

RESEND_S = 1.0  # wall seconds between SETUP_SIGNING resends while waiting for signed packets


class SigningSetupError(RuntimeError):
    """The vehicle did not take the key (the message says what it did instead)."""


@dataclass(frozen=True)
class SigningSetupReport:
    """What ``setup_signing`` saw: the vehicle now signs with our key."""

    sysid: int
    key_fingerprint: str
    attempts: int  # SETUP_SIGNING messages sent
    verified_packets: int  # packets from the vehicle that passed our signature check

    def describe(self, where: str = "") -> str:
        on = f" on {where}" if where else ""
        return (
            f"vehicle {self.sysid}{on} now signs with key {self.key_fingerprint} "
            f"({self.verified_packets} signed packet(s) verified after "
            f"{self.attempts} SETUP_SIGNING message(s))"
        )


def setup_signing_message(
    sysid: int, component: int, key: bytes, initial_timestamp: int | None = None
) -> mavlink.MAVLink_setup_signing_message:
    """SETUP_SIGNING for vehicle ``sysid`` with ``key`` and (default) our timestamp now."""
    ts = timestamp_now() if initial_timestamp is None else int(initial_timestamp)
    return mavlink.MAVLink_setup_signing_message(sysid, component, list(bytes(key)), ts)


def _check_key(key: bytes) -> None:
    if len(key) != KEY_LEN:
        raise ValueError(f"signing key must be {KEY_LEN} bytes, got {len(key)}")
    if not any(key):
        raise ValueError(
            "an all-zero key turns signing off on ArduPilot; give a real key (64 hex digits)"
        )


async def setup_signing_on_link(
    link: Link,
    sysid: int,
    key: bytes,
    *,
    component: int = 0,
    timeout_s: float = 10.0,
) -> SigningSetupReport:
    """Sign ``link`` with ``key``, send SETUP_SIGNING with it to ``sysid`` (signed: a vehicle
    without a key reads signed packets as well, and one that has the key requires them), and
    return once the vehicle's own packets verify with it (``SigningSetupError`` if not within
    ``timeout_s`` wall seconds). The initial timestamp is the link's own, so the vehicle,
    which starts one minute above it, accepts our stream as new but recent."""
    _check_key(key)
    if not (link.verifier is not None and link.verifier.key == bytes(key)):
        link.enable_signing(key)
    verifier = link.verifier
    assert verifier is not None
    baseline = verifier.peer(sysid).good
    link.send(setup_signing_message(sysid, component, key, link.mav.signing.timestamp), sysid)
    attempts = 1
    start = time.monotonic()
    next_send = start + RESEND_S
    while True:
        good = verifier.peer(sysid).good - baseline
        if good >= 2:  # two, so one lucky packet is not taken for a working link
            return SigningSetupReport(sysid, key_fingerprint(key), attempts, good)
        now = time.monotonic()
        if now - start > timeout_s:
            break
        if now >= next_send:
            ts = link.mav.signing.timestamp
            link.send(setup_signing_message(sysid, component, key, ts), sysid)
            attempts += 1
            next_send = now + RESEND_S
        await asyncio.sleep(0.02)
    why = "; ".join(link.signing_trouble([sysid])) or f"vehicle {sysid} sent nothing we could read"
    raise SigningSetupError(
        f"vehicle {sysid} on {link.endpoint} did not start signing with key "
        f"{key_fingerprint(key)} within {timeout_s:g} s after {attempts} SETUP_SIGNING "
        f"message(s): {why} (ArduPilot refuses SETUP_SIGNING while armed, and a vehicle that "
        "already has another key ignores unsigned ones except on its SERIAL0/USB port)"
    )


async def setup_signing(
    station: GroundStation, vehicle: Vehicle, key: bytes, *, timeout_s: float = 10.0
) -> SigningSetupReport:
    """``setup_signing_on_link`` for a vehicle of ``station``; refused up front while it is armed
    (as ArduPilot would), and later links of the station sign with ``key`` too."""
    _check_key(key)
    if station.registry.armed(vehicle):
        raise SigningSetupError(
            f"vehicle {vehicle.sysid} is armed: ArduPilot refuses SETUP_SIGNING while armed; "
            "disarm it first"
        )
    report = await setup_signing_on_link(
        station.link_of(vehicle),
        vehicle.sysid,
        key,
        component=vehicle.component,
        timeout_s=timeout_s,
    )
    station.signing_key = bytes(key)
    return report


async def provision(
    connection: str,
    key: bytes,
    *,
    sysid: int | None = None,
    wait_s: float = 30.0,
    timeout_s: float = 10.0,
) -> SigningSetupReport:
    """Open ``connection``, wait (``wait_s``) for vehicle ``sysid`` (default: the first heard),
    give it ``key`` and close again. The vehicle is awaited without a key, so it is found
    whether it signs already (its packets are then read unchecked) or not."""
    async with GroundStation() as station:
        await station.add_link(connection)
        try:
            found = await station.wait_for_vehicles(
                1, sysids=None if sysid is None else [sysid], timeout_s=wait_s
            )
        except NoVehicleError as exc:
            raise SigningSetupError(str(exc)) from None
        return await setup_signing(station, found[0], key, timeout_s=timeout_s)


__all__ = [
    "SigningSetupError",
    "SigningSetupReport",
    "provision",
    "setup_signing",
    "setup_signing_message",
    "setup_signing_on_link",
]
