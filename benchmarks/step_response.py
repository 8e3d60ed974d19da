"""Velocity step response of one real autopilot SITL, the data behind the vehicle profiles.

Takes off, enters the velocity mode the ground station flies (PX4 OFFBOARD, ArduCopter GUIDED),
then streams velocity setpoints (SET_POSITION_TARGET_LOCAL_NED, type_mask 3527, 20 Hz, as
``gcs fly`` does) as a sequence of steps, each held ``--hold`` seconds and followed by a
zero-velocity rest, and records LOCAL_POSITION_NED at 50 Hz. Also reads the autopilot's
velocity-loop parameters. Writes one JSON file (commands and samples in the vehicle's boot
time) that ``benchmarks/fit_vehicle_model.py`` fits ``VehicleModel`` profiles to.

    python benchmarks/step_response.py --autopilot px4 --out px4-steps.json
    python benchmarks/step_response.py --autopilot ardupilot --speedup 1 --out ap-steps.json

Only loopback traffic: the SITL is started here (tests/support/sitl.py) and stopped on exit.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pymavlink import mavutil  # noqa: E402

from gcs.link.wire.setpoints import velocity_setpoint  # noqa: E402
from tests.support.sitl import ardupilot_sitl, px4_sitl  # noqa: E402

PX4_PARAMS = (
    "MPC_XY_VEL_P_ACC",
    "MPC_XY_VEL_I_ACC",
    "MPC_XY_VEL_D_ACC",
    "MPC_XY_VEL_MAX",
    "MPC_ACC_HOR",
    "MPC_ACC_HOR_MAX",
    "MPC_JERK_MAX",
    "MPC_JERK_AUTO",
    "MPC_TILTMAX_AIR",
    "MPC_XY_VEL_ALL",
    "MPC_Z_VEL_P_ACC",
    "MPC_Z_VEL_I_ACC",
    "MPC_Z_VEL_D_ACC",
    "MPC_Z_VEL_MAX_UP",
    "MPC_Z_VEL_MAX_DN",
    "MPC_ACC_UP_MAX",
    "MPC_ACC_DOWN_MAX",
    "MPC_THR_HOVER",
    "MPC_POS_MODE",
    "SIH_KDV",
    "SIH_KDW",
    "SIH_MASS",
    "SIH_T_MAX",
    "SIH_T_TAU",
    "COM_OF_LOSS_T",
)
ARDUPILOT_PARAMS = (
    "PSC_VELXY_P",
    "PSC_VELXY_I",
    "PSC_VELXY_D",
    "PSC_VELZ_P",
    "PSC_ACCZ_P",
    "PSC_ACCZ_I",
    "PSC_JERK_XY",
    "PSC_JERK_Z",
    "WPNAV_ACCEL",
    "WPNAV_ACCEL_Z",
    "WPNAV_SPEED",
    "WPNAV_SPEED_UP",
    "WPNAV_SPEED_DN",
    "ANGLE_MAX",
    "GUID_TIMEOUT",
)

#: (north, east, down) m/s steps; each is followed by a rest at zero of the same length.
#: Horizontal steps alternate in sign so the vehicle stays near its home.
STEPS: tuple[tuple[float, float, float], ...] = (
    (0.5, 0.0, 0.0),
    (-0.5, 0.0, 0.0),
    (1.0, 0.0, 0.0),
    (-1.0, 0.0, 0.0),
    (2.35, 0.0, 0.0),
    (-2.35, 0.0, 0.0),
    (3.0, 0.0, 0.0),
    (-3.0, 0.0, 0.0),
    (0.0, 0.0, -0.5),
    (0.0, 0.0, 0.5),
    (0.0, 0.0, -1.0),
    (0.0, 0.0, 1.0),
)


class Recorder:
    """One vehicle link: sends setpoints, keeps every LOCAL_POSITION_NED with its boot time."""

    def __init__(self, url: str, sysid: int) -> None:
        self.m = mavutil.mavlink_connection(url, source_system=250, source_component=190)
        self.sysid = sysid
        self.samples: list[list[float]] = []
        self.commands: list[list[float]] = []  # [t_boot_s, vn, ve, vd]
        self.t_boot_s = 0.0
        self.text: list[str] = []
        self.last_hb: Any = None
        self._cmd = (0.0, 0.0, 0.0)
        self._next_send = 0.0
        self._next_hb = 0.0

    def pump(self, seconds: float, stream: bool = True) -> None:
        """Receive for ``seconds`` wall time, sending the setpoint at 20 Hz and a GCS heartbeat."""
        end = time.monotonic() + seconds
        while True:
            now = time.monotonic()
            if now >= end:
                return
            if now >= self._next_hb:
                self.m.mav.heartbeat_send(6, 8, 0, 0, 4)
                self._next_hb = now + 1.0
            if stream and now >= self._next_send:
                vn, ve, vd = self._cmd
                msg = velocity_setpoint(int(self.t_boot_s * 1000), self.sysid, 1, vn, ve, vd)
                self.m.mav.send(msg)
                self._next_send = now + 0.05
            msg = self.m.recv_match(blocking=True, timeout=0.01)
            if msg is None or msg.get_srcSystem() != self.sysid:
                continue
            kind = msg.get_type()
            if kind == "LOCAL_POSITION_NED":
                self.t_boot_s = msg.time_boot_ms / 1000.0
                self.samples.append([self.t_boot_s, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz])
            elif kind == "HEARTBEAT":
                self.last_hb = msg
            elif kind == "STATUSTEXT":
                self.text.append(msg.text)
                print(f"  vehicle: {msg.text}", file=sys.stderr)

    def command(self, vn: float, ve: float, vd: float) -> None:
        self._cmd = (vn, ve, vd)
        self.commands.append([self.t_boot_s, vn, ve, vd])
        self._next_send = 0.0

    def long(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.m.mav.command_long_send(self.sysid, 1, cmd, 0, *p)

    def read_params(self, names: tuple[str, ...], bytewise: bool) -> dict[str, float]:
        """PARAM_REQUEST_READ each name (retried); PX4 puts integers bytewise into the float."""
        import struct

        out: dict[str, float] = {}
        for name in names:
            for _ in range(3):
                self.m.mav.param_request_read_send(self.sysid, 1, name.encode(), -1)
                end = time.monotonic() + 1.0
                while time.monotonic() < end:
                    msg = self.m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
                    if msg is not None and msg.param_id == name:
                        value = float(msg.param_value)
                        if bytewise and msg.param_type in (1, 2, 3, 4, 5, 6):
                            value = float(struct.unpack("<i", struct.pack("<f", value))[0])
                        out[name] = value
                        break
                if name in out:
                    break
        return out


def run(autopilot: str, hold_s: float, speedup: float, instance: int) -> dict[str, Any]:
    if autopilot == "px4":
        ctx = px4_sitl(1, first_instance=instance)
        sysid = instance + 1
    else:
        ctx = ardupilot_sitl(1, speedup=speedup)
        sysid = 1
    wall = 1.0 / speedup
    with ctx as sitl:
        rec = Recorder(sitl.connect[0], sysid)
        rec.m.wait_heartbeat(timeout=60)
        ml = mavutil.mavlink
        for msg_id in (ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED, ml.MAVLINK_MSG_ID_ATTITUDE):
            rec.long(ml.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 20_000)
        rec.pump(1.0, stream=False)
        params = rec.read_params(
            PX4_PARAMS if autopilot == "px4" else ARDUPILOT_PARAMS, autopilot == "px4"
        )
        print(json.dumps(params, indent=1), file=sys.stderr)
        # arm and climb to ~8 m
        deadline = time.monotonic() + 120
        armed = False
        while not armed and time.monotonic() < deadline:
            if autopilot == "px4":
                rec.command(0.0, 0.0, 0.0)
                rec.pump(1.0)
                rec.long(ml.MAV_CMD_DO_SET_MODE, 1, 6)  # custom main mode 6 = OFFBOARD
                rec.pump(0.5)
                rec.long(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            else:
                rec.long(ml.MAV_CMD_DO_SET_MODE, 1, 4)  # GUIDED
                rec.pump(0.5 * wall, stream=False)
                rec.long(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            rec.pump(2.0 * wall, stream=autopilot == "px4")
            hb = rec.last_hb
            armed = hb is not None and bool(hb.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED)
        if not armed:
            raise SystemExit("could not arm")
        if autopilot == "px4":
            rec.command(0.0, 0.0, -1.5)
            rec.pump(6.0)
        else:
            rec.long(ml.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 8.0)
            rec.pump(10.0 * wall, stream=False)
        rec.command(0.0, 0.0, 0.0)
        rec.pump(5.0 * wall)
        t_start = rec.t_boot_s
        for step in STEPS:
            print(f"step {step}", file=sys.stderr)
            rec.command(*step)
            rec.pump(hold_s * wall)
            rec.command(0.0, 0.0, 0.0)
            rec.pump(hold_s * wall)
        rec.long(ml.MAV_CMD_NAV_LAND)
        rec.pump(3.0 * wall, stream=False)
        rec.m.close()
    return {
        "autopilot": autopilot,
        "speedup": speedup,
        "hold_s": hold_s,
        "t_steps_start_s": t_start,
        "params": params,
        "commands": rec.commands,
        "samples": rec.samples,
        "statustext": rec.text,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    ap.add_argument("--hold", type=float, default=8.0, help="seconds per step and per rest")
    ap.add_argument("--speedup", type=float, default=1.0, help="ArduCopter only")
    ap.add_argument("--instance", type=int, default=8, help="PX4 instance (UDP 14540+I)")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    data = run(a.autopilot, a.hold, a.speedup if a.autopilot == "ardupilot" else 1.0, a.instance)
    a.out.write_text(json.dumps(data))
    print(f"{len(data['samples'])} samples -> {a.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
