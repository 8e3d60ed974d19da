"""Mission transfers through the station: upload, download, and an upload read back and
compared under the vehicle's storage rules, one transfer per vehicle at a time."""

from __future__ import annotations

from collections.abc import Sequence

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.protocol.mission import MissionDownload, MissionUpload
from gcs.link.protocol.storage import compare_stored
from gcs.link.session.autopilots import profile
from gcs.link.session.station import GroundStation
from gcs.link.session.station_errors import MissionError, UploadReport
from gcs.link.session.vehicle_state import Vehicle
from gcs.scenario.mission_items import MissionItem


async def upload_mission(
    station: GroundStation,
    vehicle: Vehicle,
    items: Sequence[MissionItem],
    *,
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
    timeout_s: float = 1.5,
    retries: int = 5,
    boot_timeout_s: float = 30.0,
) -> MissionUpload:
    """Upload ``items``; first waits while the vehicle still boots (it would refuse)."""
    await station.wait_until_booted(vehicle, boot_timeout_s)
    up = MissionUpload(
        items,
        vehicle.sysid,
        vehicle.component,
        mission_type=mission_type,
        timeout_s=station.protocol_timeout(timeout_s),
        retries=retries,
        own_system=station.source_system,
    )
    await _transfer(station, vehicle, up)
    return up


async def download_mission(
    station: GroundStation,
    vehicle: Vehicle,
    *,
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
    timeout_s: float = 1.5,
    retries: int = 5,
) -> list[MissionItem]:
    down = MissionDownload(
        vehicle.sysid,
        vehicle.component,
        mission_type=mission_type,
        timeout_s=station.protocol_timeout(timeout_s),
        retries=retries,
        own_system=station.source_system,
    )
    await _transfer(station, vehicle, down)
    return down.items


async def _transfer(
    station: GroundStation, vehicle: Vehicle, transfer: MissionUpload | MissionDownload
) -> None:
    """One mission transfer per vehicle at a time; ``MissionError`` if it failed."""
    async with station.lock(vehicle, "mission"):
        await station.run_machine(vehicle.key, transfer)
    if not transfer.ok:
        raise MissionError(
            f"{transfer.error}{station.signing_trouble([vehicle.sysid], station.link_of(vehicle))}"
        )


async def upload_and_verify(
    station: GroundStation,
    vehicle: Vehicle,
    items: Sequence[MissionItem],
    *,
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
) -> UploadReport:
    """Upload, download back, compare field by field under the vehicle's storage rules
    (``gcs.link.protocol.storage``: e.g. ArduPilot's home in seq 0, its integer params)."""
    rules = profile(vehicle.flavour).storage
    sent = [rules.prepare(it) for it in items]
    started = station.clock.now()
    try:
        up = await upload_mission(station, vehicle, sent, mission_type=mission_type)
    except MissionError as exc:  # add what the vehicle said why (ArduPilot explains)
        said = vehicle.said_since(started)
        if not said:
            raise
        raise MissionError(f"{exc}{said}") from None
    back = await download_mission(station, vehicle, mission_type=mission_type)
    diffs = compare_stored(items, back, rules)
    return UploadReport(list(items), back, diffs, up.resends)
