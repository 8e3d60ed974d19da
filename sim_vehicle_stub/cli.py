"""`sim-vehicle`: run N emulated PX4 or ArduPilot vehicles on loopback.

Prints one line per vehicle (sysid and where it talks) and then ``ready`` on stdout, so a
parent process can wait for it; at the end (``--duration``, SIGTERM or SIGINT) one line
``stats {json}`` says what the vehicles received (setpoints) and what hosting them cost. Bad
options give a one-line error on stderr and exit code 2 before any socket is opened.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import sys
from pathlib import Path
from typing import Annotated

import typer

from sim_vehicle_stub.emulator import (
    DEFAULT_BOOT_TIME_S,
    FLAVOURS,
    TRANSPORTS,
    Emulator,
)
from sim_vehicle_stub.endpoint import parse_signing_key
from sim_vehicle_stub.faults import FaultConfig, LinkCut
from sim_vehicle_stub.scenario_file import ScenarioFileError, load_scenario_vehicles
from sim_vehicle_stub.vehicles import VehicleSetup, grid_setups
from swarm_base.clock import SimClock

app = typer.Typer(
    add_completion=False,
    help="MAVLink vehicle emulator (PX4 / ArduPilot flavours).",
    pretty_exceptions_enable=False,
)


# Far beyond any useful run (the loop sub-steps physics at high speedups); infinity would hang.
MAX_SPEEDUP = 1000.0


class BadOptionError(Exception):
    """An option value that cannot be used; the message is the one-line error."""


def _parse_cut(text: str) -> LinkCut:
    parts = text.split(":")
    if len(parts) not in (2, 3):
        raise BadOptionError(f"--cut {text!r}: expected T:D or T:D:SYSID (simulated seconds)")
    try:
        start, duration = float(parts[0]), float(parts[1])
        sysid = int(parts[2]) if len(parts) == 3 else None
    except ValueError:
        raise BadOptionError(f"--cut {text!r}: T and D must be numbers, SYSID an integer") from None
    if not (math.isfinite(start) and math.isfinite(duration)) or start < 0 or duration <= 0:
        raise BadOptionError(f"--cut {text!r}: need finite T >= 0 and D > 0")
    if sysid is not None and not 1 <= sysid <= 255:
        raise BadOptionError(f"--cut {text!r}: SYSID must be 1..255")
    return LinkCut(start, duration, sysid)


def _finite(
    name: str,
    value: float,
    *,
    low: float | None = None,
    above: float | None = None,
    high: float | None = None,
) -> float:
    """A number option that must be finite and (optionally) >= low, > above, <= high; NaN and
    infinity never mean anything useful here and would only fail later, after 'ready'."""
    ok = math.isfinite(value)
    ok = ok and (low is None or value >= low) and (above is None or value > above)
    ok = ok and (high is None or value <= high)
    if not ok:
        bounds = [
            f">= {low:g}" if low is not None else "",
            f"> {above:g}" if above is not None else "",
            f"<= {high:g}" if high is not None else "",
        ]
        wanted = " and ".join(b for b in bounds if b)
        raise BadOptionError(
            f"{name} must be a finite number{' ' + wanted if wanted else ''}, got {value}"
        )
    return value


def _pct(name: str, value: float) -> float:
    if not 0.0 <= value <= 100.0:  # also refuses nan
        raise BadOptionError(f"{name} must be within 0..100, got {value}")
    return value


def _vehicle_setups(
    count: int | None,
    scenario: Path | None,
    spacing: float,
    sysid_base: int,
    lat: float,
    lon: float,
    alt: float,
) -> tuple[tuple[float, float, float] | None, list[VehicleSetup]]:
    """(frame anchor or None, vehicles): a scenario's vehicles, or a grid of --count."""
    ref: tuple[float, float, float] | None = None
    setups: list[VehicleSetup]
    if scenario is not None:
        if count is not None:
            raise BadOptionError(
                "--count and --scenario exclude each other (the scenario lists the vehicles)"
            )
        try:
            ref, setups = load_scenario_vehicles(scenario)
        except ScenarioFileError as exc:
            raise BadOptionError(str(exc)) from None
    else:
        n = 1 if count is None else count
        if n < 1:
            raise BadOptionError(f"--count must be >= 1, got {n}")
        _finite("--spacing", spacing, above=0.0, high=10_000.0)
        if sysid_base < 1 or sysid_base + n - 1 > 255:
            raise BadOptionError(
                f"--sysid-base {sysid_base} with --count {n} gives sysids beyond 1..255 "
                "(MAVLink allows 255 per network; run several emulators for more)"
            )
        try:
            setups = grid_setups(n, lat, lon, alt, spacing, sysid_base)
        except ValueError as exc:
            raise BadOptionError(str(exc)) from None
    return ref, setups


def _fault_config(
    loss: float,
    loss_in: float | None,
    loss_out: float | None,
    latency_ms: float,
    jitter_ms: float,
    duplicate: float,
    cut: list[str],
    silent: list[int],
    setups: list[VehicleSetup],
) -> FaultConfig:
    """The link faults asked for; --cut and --silent must name vehicles that exist."""
    _pct("--loss", loss)
    cuts = [_parse_cut(c) for c in cut]
    known = {s.sysid for s in setups}
    for sysid, option in [(c.sysid, "--cut") for c in cuts] + [(s, "--silent") for s in silent]:
        if sysid is not None and sysid not in known:
            raise BadOptionError(f"{option}: no vehicle has sysid {sysid}")
    faults = FaultConfig(
        loss_in_pct=_pct("--loss-in", loss if loss_in is None else loss_in),
        loss_out_pct=_pct("--loss-out", loss if loss_out is None else loss_out),
        latency_s=latency_ms / 1000.0,
        jitter_s=jitter_ms / 1000.0,
        duplicate_pct=_pct("--duplicate", duplicate),
        cuts=cuts,
        silent_sysids=set(silent),
    )
    return faults


def build_emulator(
    count: int | None,
    flavour: str,
    sysid_base: int,
    base_port: int | None,
    transport: str | None,
    host: str,
    spacing: float,
    scenario: Path | None,
    speedup: float,
    signing_key: str | None,
    loss: float,
    loss_in: float | None,
    loss_out: float | None,
    latency_ms: float,
    jitter_ms: float,
    duplicate: float,
    cut: list[str],
    silent: list[int],
    boot_time: float | None,
    lat: float,
    lon: float,
    alt: float,
    local_base_port: int | None = None,
    noise: bool = True,
    seed: int = 0,
    coalesce: bool = False,
) -> Emulator:
    """Validate the options and build the emulator (nothing is bound yet)."""
    if flavour not in FLAVOURS:
        raise BadOptionError(f"--flavour must be one of {', '.join(FLAVOURS)}, got {flavour!r}")
    if transport is not None and transport not in TRANSPORTS:
        raise BadOptionError(
            f"--transport must be one of {', '.join(TRANSPORTS)}, got {transport!r}"
        )
    _finite("--speedup", speedup, above=0.0, high=MAX_SPEEDUP)
    if coalesce and transport != "shared-udp":
        raise BadOptionError("--coalesce needs --transport shared-udp (one socket for all)")
    if boot_time is not None:
        _finite("--boot-time", boot_time, low=0.0)
    _finite("--latency-ms", latency_ms, low=0.0)
    _finite("--jitter-ms", jitter_ms, low=0.0)
    _finite("--lat", lat, low=-90.0, high=90.0)
    _finite("--lon", lon, low=-180.0, high=180.0)
    _finite("--alt", alt, low=-500.0, high=10_000.0)
    if base_port is not None and not 1 <= base_port <= 65535:
        raise BadOptionError(f"--base-port must be 1..65535, got {base_port}")
    if local_base_port is not None and not 1 <= local_base_port <= 65535:
        raise BadOptionError(f"--local-base-port must be 1..65535, got {local_base_port}")
    key = None
    if signing_key is not None:
        try:
            key = parse_signing_key(signing_key)
        except ValueError as exc:
            raise BadOptionError(f"--signing-key: {exc}") from None
    ref, setups = _vehicle_setups(count, scenario, spacing, sysid_base, lat, lon, alt)
    faults = _fault_config(
        loss, loss_in, loss_out, latency_ms, jitter_ms, duplicate, cut, silent, setups
    )
    try:
        return Emulator(
            setups,
            flavour=flavour,
            transport=transport,
            base_port=base_port,
            host=host,
            local_base_port=local_base_port,
            clock=SimClock(speedup),
            signing_key=key,
            faults=faults,
            boot_time_s=boot_time,
            ref=ref,
            estimate_noise=noise,
            seed=seed,
            coalesce=coalesce,
        )
    except ValueError as exc:
        raise BadOptionError(str(exc)) from None


async def _serve(emu: Emulator, duration: float | None) -> None:
    await emu.start()
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    try:
        for sysid, (h, port) in emu.addresses().items():
            i = emu.by_sysid[sysid].index
            if emu.transport == "tcp":
                where = f"tcp server {h}:{port}"
            else:
                remote = emu.base_port + (0 if emu.transport == "shared-udp" else i)
                where = f"udp {h}:{port} -> {emu.host}:{remote}"
            _say(f"sysid {sysid} {emu.flavour}: {where}")
        _say("ready")
        if duration is None:
            await stop.wait()
        else:
            waits = [
                asyncio.ensure_future(stop.wait()),
                asyncio.ensure_future(emu.clock.sleep(duration)),
            ]
            await asyncio.wait(waits, return_when=asyncio.FIRST_COMPLETED)
            for w in waits:
                w.cancel()
    finally:
        await emu.stop()
    _say("stats " + json.dumps(_exit_stats(emu)))


def _say(line: str) -> None:
    """A status line on stdout; a reader that went away (``sim-vehicle | head -1``) must not
    stop the vehicles: the rest goes to /dev/null, as Python's docs advise."""
    try:
        print(line, flush=True)
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


def _exit_stats(emu: Emulator) -> dict[str, float | int]:
    """What the vehicles received and what hosting them cost, printed at exit (one line) so a
    benchmark or a test can set it against what its ground station sent."""
    rates = emu.measured_rates()
    return {
        "vehicles": len(emu.setups),
        "setpoints_received": emu.stats.setpoints_received,
        "telemetry_messages": emu.stats.telemetry_messages,
        "thinned_wakeups": emu.stats.thinned_wakeups,
        "skipped_sim_s": round(emu.stats.skipped_sim_s, 3),
        "sim_elapsed_s": round(rates["sim_elapsed_s"], 3),
        "cpu_pct": round(rates["cpu_pct"], 1),
    }


@app.command()
def run(
    count: Annotated[int | None, typer.Option(help="Number of vehicles (default 1).")] = None,
    flavour: Annotated[
        str, typer.Option("--flavour", "--flavor", help="px4 or ardupilot.")
    ] = "px4",
    sysid_base: Annotated[int, typer.Option(help="Sysid of the first vehicle.")] = 1,
    base_port: Annotated[
        int | None,
        typer.Option(
            help="UDP: vehicle i sends to base+i (14540). TCP: listens on base+10i (5760)."
        ),
    ] = None,
    transport: Annotated[
        str | None, typer.Option(help="udp (PX4 default), tcp (ArduPilot default) or shared-udp.")
    ] = None,
    host: Annotated[str, typer.Option(help="Address to bind and send to.")] = "127.0.0.1",
    local_base_port: Annotated[
        int | None,
        typer.Option(help="UDP: vehicle i sends from this+i (PX4 SITL: 14580); default any."),
    ] = None,
    spacing: Annotated[float, typer.Option(help="Metres between vehicles on the grid.")] = 5.0,
    scenario: Annotated[
        Path | None,
        typer.Option(help="Scenario dir: vehicles at their starts, with their battery."),
    ] = None,
    speedup: Annotated[float, typer.Option(help="Run S times faster than real time.")] = 1.0,
    signing_key: Annotated[
        str | None, typer.Option(help="MAVLink 2 signing key, 64 hex digits.")
    ] = None,
    loss: Annotated[float, typer.Option(help="Packet loss %% both ways.")] = 0.0,
    loss_in: Annotated[float | None, typer.Option(help="Loss %% GCS -> vehicle.")] = None,
    loss_out: Annotated[float | None, typer.Option(help="Loss %% vehicle -> GCS.")] = None,
    latency_ms: Annotated[float, typer.Option(help="One-way latency (simulated ms).")] = 0.0,
    jitter_ms: Annotated[float, typer.Option(help="Extra random latency up to this.")] = 0.0,
    duplicate: Annotated[float, typer.Option(help="Duplicated outgoing packets %%.")] = 0.0,
    cut: Annotated[
        list[str] | None, typer.Option(help="Link cut T:D[:SYSID] in simulated seconds.")
    ] = None,
    silent: Annotated[
        list[int] | None, typer.Option(help="Sysid of a vehicle that never answers.")
    ] = None,
    boot_time: Annotated[
        float | None,
        typer.Option(help=f"Seconds until arming is allowed (default {DEFAULT_BOOT_TIME_S})."),
    ] = None,
    lat: Annotated[float, typer.Option(help="Grid reference latitude.")] = 47.397742,
    lon: Annotated[float, typer.Option(help="Grid reference longitude.")] = 8.545594,
    alt: Annotated[float, typer.Option(help="Ground altitude AMSL, metres.")] = 488.0,
    duration: Annotated[
        float | None, typer.Option(help="Stop after this many simulated seconds.")
    ] = None,
    noise: Annotated[
        bool,
        typer.Option(
            "--noise/--no-noise",
            help="Report estimates with a real EKF's noise and offsets (ArduPilot; PX4 exact).",
        ),
    ] = True,
    seed: Annotated[int, typer.Option(help="Seed of the estimate noise.")] = 0,
    coalesce: Annotated[
        bool,
        typer.Option(
            "--coalesce",
            help="shared-udp: each wake-up's telemetry of all vehicles shares datagrams of up"
            " to 1400 bytes (a router or mesh radio that batches).",
        ),
    ] = False,
) -> None:
    """Run emulated vehicles until interrupted (or for --duration)."""
    try:
        emu = build_emulator(
            count,
            flavour,
            sysid_base,
            base_port,
            transport,
            host,
            spacing,
            scenario,
            speedup,
            signing_key,
            loss,
            loss_in,
            loss_out,
            latency_ms,
            jitter_ms,
            duplicate,
            cut or [],
            silent or [],
            boot_time,
            lat,
            lon,
            alt,
            local_base_port,
            noise,
            seed,
            coalesce,
        )
        if duration is not None:
            _finite("--duration", duration, above=0.0)
    except BadOptionError as exc:
        _fail(str(exc))
    try:
        asyncio.run(_serve(emu, duration))
    except OSError as exc:
        _fail(f"cannot open the vehicle sockets: {exc}")
    except KeyboardInterrupt:
        pass


def _fail(message: str) -> None:
    print(f"sim-vehicle: error: {message}", file=sys.stderr)
    raise SystemExit(2)


def main() -> None:
    """Console-script entry point: click usage errors become one-line errors, exit 2."""
    signal.signal(signal.SIGINT, signal.default_int_handler)  # Ctrl-C is KeyboardInterrupt again
    try:
        app(standalone_mode=False)
    except (typer.Abort, KeyboardInterrupt):  # KeyboardInterrupt: while typer builds commands
        raise SystemExit(130) from None
    except Exception as exc:
        # typer's (vendored click) usage errors carry exit_code 2 and format_message()
        if getattr(exc, "exit_code", None) == 2 and hasattr(exc, "format_message"):
            _fail(" ".join(str(exc.format_message()).split()))
        raise


if __name__ == "__main__":
    main()
