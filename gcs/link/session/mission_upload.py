"""Uploading a mission file to a vehicle: its mission, fence and rally parts, each read back."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.protocol.mission import (
    MISSION_TYPE_NAMES,
)
from gcs.link.protocol.modes import Flavour
from gcs.link.session.mission_transfer import upload_and_verify
from gcs.link.session.station import GroundStation
from gcs.link.session.station_errors import UploadReport
from gcs.link.session.vehicle_state import Vehicle
from gcs.scenario.mission_items import MissionItem, MissionPlan


def items_for_vehicle(plan: MissionPlan, flavour: Flavour) -> list[MissionItem]:
    """The mission items to upload to a vehicle of ``flavour``, numbered from 0.

    ArduPilot keeps home in seq 0, so it gets the file's home item (``.waypoints``) or one made
    from the plan's planned home (``.plan``); PX4 and others get the navigation items only.
    """
    nav = plan.nav_items
    if flavour is Flavour.ARDUPILOT:
        if plan.home_is_item0:
            home = plan.items[0]
        else:
            lat, lon, alt = plan.home if plan.home is not None else (0.0, 0.0, 0.0)
            home = MissionItem(
                seq=0,
                frame=mavlink.MAV_FRAME_GLOBAL,
                command=mavlink.MAV_CMD_NAV_WAYPOINT,
                current=0,
                autocontinue=1,
                x=round(lat * 1e7),
                y=round(lon * 1e7),
                z=alt,
            )
        seqd = [home, *nav]
    else:
        seqd = nav
    return [_with_seq(it, i) for i, it in enumerate(seqd)]


def _with_seq(item: MissionItem, seq: int) -> MissionItem:
    if item.seq == seq:
        return item
    values = {name: getattr(item, name) for name in item.__dataclass_fields__}
    values["seq"] = seq
    return MissionItem(**values)


async def upload_plan(
    station: GroundStation, vehicle: Vehicle, plan: MissionPlan
) -> dict[str, UploadReport]:
    """Upload a mission file's mission (and its fence and rally points when it has any),
    each read back and compared; keyed "mission" / "fence" / "rally"."""
    reports: dict[str, UploadReport] = {}
    parts = [
        (mavlink.MAV_MISSION_TYPE_MISSION, items_for_vehicle(plan, vehicle.flavour)),
        (mavlink.MAV_MISSION_TYPE_FENCE, [_with_seq(it, i) for i, it in enumerate(plan.fence)]),
        (mavlink.MAV_MISSION_TYPE_RALLY, [_with_seq(it, i) for i, it in enumerate(plan.rally)]),
    ]
    for mission_type, items in parts:
        if mission_type != mavlink.MAV_MISSION_TYPE_MISSION and not items:
            continue
        reports[MISSION_TYPE_NAMES[mission_type]] = await upload_and_verify(
            station, vehicle, items, mission_type=mission_type
        )
    return reports
