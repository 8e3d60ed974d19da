"""Telemetry rate requests: what to ask a vehicle for so it streams at the control rate.

ArduPilot on a fresh parameter store streams nothing but HEARTBEAT until asked, so the GCS
always asks: MAV_CMD_SET_MESSAGE_INTERVAL per message (param1 message id, param2 interval in
µs), and, for autopilots that refuse that command, the legacy REQUEST_DATA_STREAM groups.
"""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.protocol.command import CommandRequest

#: (message id, rate as a fraction of the control rate; 0 = fixed 1 Hz; < 0 = stop it)
TELEMETRY_MESSAGES: tuple[tuple[int, float], ...] = (
    (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1.0),
    (mavlink.MAVLINK_MSG_ID_SYS_STATUS, 0.0),
    (mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, 0.0),
    (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 0.0),
    (mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0.0),
)

#: What autopilots stream by default and nothing here reads: a flight stops them, which spares
#: the radio and the ground station's receive path. Measured on PX4 1.15 SITL's offboard link
#: (udp 14540): HIGHRES_IMU and ATTITUDE_QUATERNION at 50 Hz, ODOMETRY at 30 Hz, nine more at
#: 10 Hz, about 250 messages/s per vehicle where a flight reads about 45. PX4 refuses to stop
#: MISSION_CURRENT (MAV_RESULT_FAILED), so it is not asked; TIMESYNC, PING, ESTIMATOR_STATUS
#: and Open Drone ID are left alone.
UNUSED_MESSAGES: tuple[tuple[int, float], ...] = tuple(
    (msg_id, -1.0)
    for msg_id in (
        mavlink.MAVLINK_MSG_ID_HIGHRES_IMU,
        mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
        mavlink.MAVLINK_MSG_ID_ODOMETRY,
        mavlink.MAVLINK_MSG_ID_ATTITUDE,
        mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET,
        mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
        mavlink.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT,
        mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
        mavlink.MAVLINK_MSG_ID_ALTITUDE,
        mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR,
        mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE,
        mavlink.MAVLINK_MSG_ID_VIBRATION,
        mavlink.MAVLINK_MSG_ID_VFR_HUD,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
        mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
    )
)

#: REQUEST_DATA_STREAM groups that carry the same messages (position, status).
LEGACY_STREAMS: tuple[int, ...] = (
    mavlink.MAV_DATA_STREAM_POSITION,
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS,
    mavlink.MAV_DATA_STREAM_EXTRA3,
)


def interval_us(rate_hz: float) -> float:
    """MAV_CMD_SET_MESSAGE_INTERVAL param2: µs between messages (-1 disables)."""
    return -1.0 if rate_hz <= 0 else 1e6 / rate_hz


def interval_requests(
    target_system: int,
    target_component: int,
    control_rate_hz: float,
    messages: tuple[tuple[int, float], ...] = TELEMETRY_MESSAGES,
) -> list[CommandRequest]:
    """One SET_MESSAGE_INTERVAL command per telemetry message."""
    out = []
    for msg_id, fraction in messages:
        rate = control_rate_hz * fraction if fraction > 0 else (1.0 if fraction == 0 else 0.0)
        out.append(
            CommandRequest.make(
                mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                float(msg_id),
                interval_us(rate),
                target_system=target_system,
                target_component=target_component,
            )
        )
    return out


def legacy_stream_requests(
    target_system: int, target_component: int, control_rate_hz: float
) -> list[Any]:
    """REQUEST_DATA_STREAM messages (no ACK exists for these; send them a few times)."""
    rate = max(1, round(control_rate_hz))
    return [
        mavlink.MAVLink_request_data_stream_message(
            target_system, target_component, stream, rate, 1
        )
        for stream in LEGACY_STREAMS
    ]
