"""Real autopilot SITL for the test suite: find it, start N instances, stop them.

ArduCopter SITL is found as the binary named by ``ARDUPILOT_SITL`` or beside the repository
in ``../shared/sitl/`` (CI's layout); PX4 SITL as ``PX4_SITL`` (the ``start-px4-sitl`` script)
or ``../shared/px4-sitl/``. Where neither exists the tests that need them skip, saying how to
enable them, so the README's test command passes on any machine.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT.parent / "shared"
ARDUPILOT_DIR = SHARED / "sitl"
PX4_DIR = SHARED / "px4-sitl"
DEFAULT_HOME = (47.397742, 8.545594, 488.0)


def loop_overload(summary: dict, method: str = "priority", limit: float = 0.02) -> str | None:
    """Why a flight cannot judge timing (None if it can): the ground station's own count of
    control ticks that ran late (its process starved of CPU, e.g. by a busy CI host) above
    ``limit`` of all ticks. Its vehicles then flew on stale setpoints, not the law's."""
    flight = summary["flights"][method]
    ticks, late = flight.get("ticks") or 0, flight.get("late_ticks") or 0
    if ticks and late / ticks > limit:
        return f"{late} of {ticks} control ticks ran late (p99 {flight.get('tick_ms_p99'):.1f} ms)"
    return None


def ardupilot_binary() -> Path | None:
    """The ArduCopter SITL binary, or None where this machine has none."""
    named = os.environ.get("ARDUPILOT_SITL")
    if named:
        path = Path(named)
        return path if path.is_file() else None
    path = ARDUPILOT_DIR / "arducopter"
    return path if path.is_file() else None


def px4_launcher() -> Path | None:
    """PX4's ``start-px4-sitl`` script, or None where this machine has none."""
    named = os.environ.get("PX4_SITL")
    path = Path(named) if named else PX4_DIR / "start-px4-sitl"
    return path if path.is_file() else None


def px4_events_metadata() -> Path | None:
    """The events metadata of the PX4 build ``px4_launcher`` starts (``etc/extras``)."""
    launcher = px4_launcher()
    if launcher is None:
        return None
    path = launcher.parent / "etc" / "extras" / "all_events.json.xz"
    return path if path.is_file() else None


def require_ardupilot() -> Path:
    """The SITL binary, or skip the calling test with a reason that says how to enable it."""
    binary = ardupilot_binary()
    if binary is None:
        pytest.skip(
            "ArduCopter SITL not found: set ARDUPILOT_SITL=/path/to/arducopter or put "
            f"ArduPilot's SITL build at {ARDUPILOT_DIR}/arducopter (CI has it)"
        )
    return binary


def require_px4() -> Path:
    """PX4's launcher, or skip the calling test with a reason that says how to enable it."""
    launcher = px4_launcher()
    if launcher is None:
        pytest.skip(
            "PX4 SITL not found: set PX4_SITL=/path/to/start-px4-sitl or put PX4's SITL "
            f"build at {PX4_DIR} (CI has it)"
        )
    return launcher


def _tcp_block_free(base: int, n: int) -> bool:
    """Ports base+10*i+{0,2,3} for every instance bind on loopback (SITL's SERIAL0/1/2)."""
    for i in range(n):
        for off in (0, 2, 3):
            with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
                try:
                    s.bind(("127.0.0.1", base + 10 * i + off))
                except OSError:
                    return False
    return True


def free_sitl_base(n: int) -> int:
    """A base port with 10*n free TCP ports above it, for ``n`` ArduCopter instances."""
    for _ in range(200):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", 0))
            base = int(s.getsockname()[1])
        base -= base % 10
        if base + 10 * n < 65000 and _tcp_block_free(base, n):
            return base
    raise RuntimeError("no free block of TCP ports for SITL")


@dataclass
class SitlSwarm:
    """Running SITL instances: connection strings in sysid order, and their processes."""

    connect: list[str]
    sysids: list[int]
    workdir: Path
    procs: list[subprocess.Popen[bytes]] = field(default_factory=list)
    pids: list[int] = field(default_factory=list)

    def stop(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.terminate()
        for pid in self.pids:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pid, signal.SIGTERM)
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, signal.SIGTERM)
        deadline = time.monotonic() + 10.0
        for proc in self.procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            if proc.poll() is None:
                proc.kill()
                proc.wait()


def _home_arg(home: Sequence[float]) -> str:
    lat, lon, alt = home[:3]
    heading = home[3] if len(home) > 3 else 0.0
    return f"{lat:.7f},{lon:.7f},{alt:.2f},{heading:g}"


@contextlib.contextmanager
def ardupilot_sitl(
    n: int,
    *,
    homes: Sequence[Sequence[float]] | None = None,
    speedup: float = 1.0,
    params: dict[str, float] | None = None,
) -> Iterator[SitlSwarm]:
    """Start ``n`` ArduCopter SITL instances on free loopback TCP ports (sysid i+1, quad '+'),
    each in its own work dir; stopped on exit. ``params`` are written into a defaults file
    after ArduPilot's own ``copter.parm``. Skips the test where SITL is absent."""
    binary = require_ardupilot()
    workdir = Path(tempfile.mkdtemp(prefix="sitl-"))
    base = free_sitl_base(n)
    defaults = [str(p) for p in (binary.parent / "copter.parm",) if p.is_file()]
    if params:
        extra = workdir / "extra.parm"
        extra.write_text("".join(f"{k} {v:g}\n" for k, v in params.items()))
        defaults.append(str(extra))
    swarm = SitlSwarm(connect=[], sysids=[], workdir=workdir)
    try:
        for i in range(n):
            home = homes[i] if homes is not None else DEFAULT_HOME
            d = workdir / str(i)
            d.mkdir()
            port = base + 10 * i
            cmd = [
                str(binary),
                "--model",
                "+",
                "--speedup",
                f"{speedup:g}",
                "--slave",
                "0",
                "--sim-address=127.0.0.1",
                "--base-port",
                str(port),
                "-I",
                str(i),
                "--sysid",
                str(i + 1),
                "--home",
                _home_arg(home),
            ]
            if defaults:
                cmd += ["--defaults", ",".join(defaults)]
            out = (d / "sitl.out").open("wb")
            # SITL exits when its parent goes away: this test process is that parent
            proc = subprocess.Popen(
                cmd, cwd=d, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT
            )
            swarm.procs.append(proc)
            swarm.connect.append(f"tcp:127.0.0.1:{port}")
            swarm.sysids.append(i + 1)
        _wait_listening([int(c.rsplit(":", 1)[1]) for c in swarm.connect], swarm)
        yield swarm
    finally:
        swarm.stop()
        shutil.rmtree(workdir, ignore_errors=True)


def _wait_listening(ports: Sequence[int], swarm: SitlSwarm, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    for port, proc in zip(ports, swarm.procs, strict=True):
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"SITL on port {port} exited with {proc.returncode}")
            # a probe connect would be taken as SERIAL0's one client: look, don't touch
            if _is_listening(port):
                break
            if time.monotonic() > deadline:
                raise RuntimeError(f"SITL did not listen on TCP {port} within {timeout_s:g} s")
            time.sleep(0.1)


def _is_listening(port: int) -> bool:
    """Whether something listens on TCP ``port`` (read from /proc, without connecting)."""
    hexport = f":{port:04X}"
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with contextlib.suppress(OSError), open(table) as fh:
            for line in fh.readlines()[1:]:
                cols = line.split()
                if cols[1].endswith(hexport) and cols[3] == "0A":
                    return True
    return False


@contextlib.contextmanager
def px4_sitl(
    n: int,
    *,
    first_instance: int = 0,
    homes: Sequence[Sequence[float]] | None = None,
    stagger_s: float = 3.0,
) -> Iterator[SitlSwarm]:
    """Start ``n`` PX4 SIH SITL instances through ``start-px4-sitl`` (instance i: sysid i+1,
    API link to UDP 14540+i); stopped on exit. Skips the test where PX4 SITL is absent.

    Instances start ``stagger_s`` apart: five booting at once on two cores starve each
    other's simulated sensors while EKF2 aligns, and an instance then flies on with a wrong
    heading or bias ("Compass needs calibration", "High Gyro Bias")."""
    launcher = require_px4()
    if first_instance + n > 10:
        raise ValueError("PX4 instances above 9 share UDP 14549; keep first_instance + n <= 10")
    workdir = Path(tempfile.mkdtemp(prefix="px4-sitl-"))
    swarm = SitlSwarm(connect=[], sysids=[], workdir=workdir)
    try:
        for k in range(n):
            i = first_instance + k
            sub = workdir / f"i{i}"
            args = [str(launcher), "1", "--first-instance", str(i), "--dir", str(sub)]
            if homes is not None:
                sub.mkdir()
                h = homes[k]
                (sub / "home.txt").write_text(f"{h[0]:.7f},{h[1]:.7f},{h[2]:.2f}\n")
                args += ["--homes", str(sub / "home.txt")]
            if k:
                time.sleep(stagger_s)
            subprocess.run(args, check=True, capture_output=True, timeout=60)
            swarm.pids += [int(x) for x in (sub / "pids").read_text().split()]
            swarm.connect.append(f"udpin:127.0.0.1:{14540 + i}")
            swarm.sysids.append(i + 1)
        yield swarm
    finally:
        swarm.stop()
        shutil.rmtree(workdir, ignore_errors=True)


def battery_blind(scenario_path: Path, tmp_path: Path) -> Path:
    """A copy of a scenario whose law compares batteries in 1000 % buckets, i.e. not at all.

    Why: in the x10 scenario drones 1, 2 and 5 share a mission rank, so the law orders them by
    battery (1 % buckets). SITL batteries are not the scenario's: ArduCopter's read 98-100 %,
    PX4 SIH's settle near 61 %, both with +-1 % jitter, so on SITL the order among those three
    flips at random during a flight, and who yields to whom with it. The scenario's batteries
    (10, 30, 40 %) give sysid order; so do equal buckets, offline and on SITL alike."""
    from dataclasses import replace

    from gcs.scenario.loading import load_scenario
    from gcs.scenario.saving import save_scenario

    scenario = load_scenario(scenario_path)
    law = {**(scenario.extra.get("law") or {}), "battery_bucket": 1000.0}
    copy = replace(scenario, extra={**scenario.extra, "law": law})
    return save_scenario(copy, tmp_path / "battery-blind")
