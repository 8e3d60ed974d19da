"""Fit a ``VelocityLoop`` to a recorded step response (``benchmarks/step_response.py``).

Replays the recorded setpoints through a per-axis copy of the loop (pure Python, fast enough
for an optimizer) and fits its constants to the recorded velocity with scipy's Nelder-Mead,
once with the autopilot's own PID gains held at their parameter values (only drag and the
thrust lag free) and once with every constant free. Then it replays the same setpoints
through the real ``Fleet`` with the chosen profile, and through the default point-mass model,
and prints the RMS velocity error of each (the numbers quoted in ``swarm_base/vehicle_models``).

    python benchmarks/fit_vehicle_model.py px4-steps.json [--profile px4-sih]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import minimize

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from swarm_base.dynamics import VehicleModel  # noqa: E402
from swarm_base.vehicle_models import replay_setpoints, vehicle_model  # noqa: E402

DT = 0.005


def load(path: Path) -> dict[str, Any]:
    """The recording in ENU: commands (t, e, n, u) and samples (t, ve, vn, vu) from the steps."""
    d = json.loads(path.read_text())
    t0 = d["t_steps_start_s"]
    c = np.array(d["commands"])
    s = np.array(d["samples"])
    c = c[c[:, 0] >= t0 - 1e-6]
    # the steps only: not the landing that follows the last rest
    s = s[(s[:, 0] >= t0) & (s[:, 0] <= c[-1, 0] + d["hold_s"])]
    cmd = np.column_stack([c[:, 0], c[:, 2], c[:, 1], -c[:, 3]])
    vel = np.column_stack([s[:, 0], s[:, 5], s[:, 4], -s[:, 6]])
    return {"cmd": cmd, "vel": vel, "params": d["params"], "autopilot": d["autopilot"]}


def replay_axis(
    cmd_t: np.ndarray, cmd_v: np.ndarray, t_out: np.ndarray, v0: float, k: tuple[float, ...]
) -> np.ndarray:
    """One axis of ``Fleet._loop_accel`` (no limits: they are not reached in the steps)."""
    kp, ki, kd, drag, tau = k
    alpha = 1.0 - math.exp(-DT / max(tau, 1e-9))
    v, integ, a_thr, a = v0, 0.0, 0.0, 0.0
    out = np.empty(len(t_out))
    t, ci, oi = float(t_out[0]), 0, 0
    sp = 0.0
    while oi < len(t_out):
        while ci < len(cmd_t) and cmd_t[ci] <= t:
            sp = float(cmd_v[ci])
            ci += 1
        while oi < len(t_out) and t_out[oi] <= t:
            out[oi] = v
            oi += 1
        e = sp - v
        demand = kp * e + integ - kd * a
        integ += ki * e * DT
        a_thr += (demand - a_thr) * alpha
        a = a_thr - drag * v
        v += a * DT
        t += DT
    return out


def replay_lag_axis(
    cmd_t: np.ndarray, cmd_v: np.ndarray, t_out: np.ndarray, v0: float, k: tuple[float, ...]
) -> np.ndarray:
    """One axis of ``Fleet._lag_accel``: first-order lag ``tau``, acceleration limit ``amax``."""
    tau, amax = k
    v = v0
    out = np.empty(len(t_out))
    t, ci, oi, sp = float(t_out[0]), 0, 0, 0.0
    while oi < len(t_out):
        while ci < len(cmd_t) and cmd_t[ci] <= t:
            sp = float(cmd_v[ci])
            ci += 1
        while oi < len(t_out) and t_out[oi] <= t:
            out[oi] = v
            oi += 1
        v += min(amax, max(-amax, (sp - v) / max(tau, DT))) * DT
        t += DT
    return out


def fit_lag_axis(rec: dict[str, Any], axis: int) -> tuple[tuple[float, ...], float]:
    """Best (tau, amax) of the point-mass structure for one axis."""
    cmd, vel = rec["cmd"], rec["vel"]

    def cost(x: np.ndarray) -> float:
        k = (abs(x[0]), abs(x[1]))
        model = replay_lag_axis(cmd[:, 0], cmd[:, axis], vel[:, 0], vel[0, axis], k)
        return float(np.sqrt(np.mean((model - vel[:, axis]) ** 2)))

    res = minimize(cost, np.array([0.3, 3.0]), method="Nelder-Mead", options={"xatol": 1e-4})
    return (abs(res.x[0]), abs(res.x[1])), float(res.fun)


def fit_axis(
    rec: dict[str, Any], axis: int, fixed: dict[str, float] | None, start: list[float]
) -> tuple[tuple[float, ...], float]:
    """Best (kp, ki, kd, drag, tau) for one axis; ``fixed`` holds gains that are not fitted."""
    cmd, vel = rec["cmd"], rec["vel"]
    names = ("kp", "ki", "kd", "drag", "tau")
    free = [n for n in names if not fixed or n not in fixed]

    def full(x: np.ndarray) -> tuple[float, ...]:
        vals = dict(zip(free, np.abs(x), strict=True))
        return tuple(vals[n] if n in vals else fixed[n] for n in names)  # type: ignore[index]

    def cost(x: np.ndarray) -> float:
        model = replay_axis(cmd[:, 0], cmd[:, axis], vel[:, 0], vel[0, axis], full(x))
        return float(np.sqrt(np.mean((model - vel[:, axis]) ** 2)))

    x0 = np.array([s for n, s in zip(names, start, strict=True) if n in free])
    res = minimize(cost, x0, method="Nelder-Mead", options={"xatol": 1e-4, "fatol": 1e-6})
    return full(res.x), float(res.fun)


def rms_report(rec: dict[str, Any], name: str, model: VehicleModel) -> None:
    vel = rec["vel"]
    got = replay_setpoints(rec["cmd"], vel[:, 0], vel[0, 1:], model, DT)
    err = got - vel[:, 1:]
    moving = np.abs(rec_cmd_at(rec, vel[:, 0])) > 0
    for label, cols in (("east", [0]), ("north", [1]), ("vertical", [2])):
        e = err[:, cols]
        print(
            f"  {name:11s} {label:10s} RMS velocity error {np.sqrt(np.mean(e**2)):.3f} m/s, "
            f"max {np.max(np.abs(e)):.3f} m/s"
        )
    n_moving = int(moving.any(1).sum())
    print(f"  {name:11s} samples {len(vel)}, of them under a nonzero setpoint {n_moving}")


def rec_cmd_at(rec: dict[str, Any], t: np.ndarray) -> np.ndarray:
    cmd = rec["cmd"]
    k = np.searchsorted(cmd[:, 0], t, side="right") - 1
    return cmd[np.maximum(k, 0), 1:]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recording", type=Path)
    ap.add_argument("--profile", default=None, help="a profile to check against the data")
    a = ap.parse_args()
    rec = load(a.recording)
    p = rec["params"]
    print(f"{rec['autopilot']}: {len(rec['vel'])} samples, {len(rec['cmd'])} setpoint changes")
    fixed_xy = fixed_z = None
    if rec["autopilot"] == "px4":
        fixed_xy = {
            "kp": p["MPC_XY_VEL_P_ACC"],
            "ki": p["MPC_XY_VEL_I_ACC"],
            "kd": p["MPC_XY_VEL_D_ACC"],
        }
        fixed_z = {
            "kp": p["MPC_Z_VEL_P_ACC"],
            "ki": p["MPC_Z_VEL_I_ACC"],
            "kd": p["MPC_Z_VEL_D_ACC"],
        }
    for label, axis in (("north", 2), ("up", 3)):
        (tau, amax), err = fit_lag_axis(rec, axis)
        print(
            f"{label}: point-mass lag tau {tau:.3f} s, accel limit {amax:.2f} m/s^2 "
            f"-> RMS {err:.3f} m/s"
        )
        fixed = fixed_xy if axis == 2 else fixed_z
        start = [*(fixed or {"kp": 2.0, "ki": 0.5, "kd": 0.1}).values(), 1.0, 0.1]
        if fixed:
            k, err = fit_axis(rec, axis, fixed, start)
            print(
                f"{label}: gains = params, fitted drag {k[3]:.3f} /s tau {k[4]:.3f} s "
                f"-> RMS {err:.3f} m/s"
            )
        k, err = fit_axis(rec, axis, None, start)
        print(
            f"{label}: all free kp {k[0]:.3f} ki {k[1]:.3f} kd {k[2]:.3f} drag {k[3]:.3f} "
            f"tau {k[4]:.3f} -> RMS {err:.3f} m/s"
        )
    print("Fleet replay (the real model code):")
    rms_report(rec, "point-mass", VehicleModel())
    if a.profile:
        rms_report(rec, a.profile, vehicle_model(a.profile))


if __name__ == "__main__":
    main()
