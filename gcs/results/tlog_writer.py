"""Writing .tlog files: every MAVLink packet both ways with its time; a record as a tlog."""

from __future__ import annotations

import time
from pathlib import Path
from types import TracebackType

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.frames import Origin
from gcs.results.metrics import RunRecord
from gcs.results.tlog_scan import MAV_AUTOPILOT_INVALID, MAV_TYPE_GCS, STAMP


class TlogWriter:
    """Append raw MAVLink packets (either direction) to a .tlog file."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "ab", buffering=0)  # noqa: SIM115 - lives as long as the run
        self.packets = 0

    def write(self, packet: bytes, t_us: int | None = None) -> None:
        """Log one packet, stamped ``t_us`` (microseconds since the UNIX epoch; now if None)."""
        if t_us is None:
            t_us = int(time.time() * 1e6)
        self._f.write(STAMP.pack(t_us) + bytes(packet))
        self.packets += 1

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def write_record_tlog(
    record: RunRecord,
    path: str | Path,
    origin: Origin,
    *,
    rate_hz: float | None = None,
    epoch_s: float = 1_700_000_000.0,
    gcs_sysid: int = 255,
    log_speedup: float = 1.0,
) -> int:
    """Write a run as the telemetry a swarm would have sent: per vehicle GLOBAL_POSITION_INT
    at ``rate_hz`` (default: the record's own rate), HEARTBEAT and SYS_STATUS at 1 Hz, plus the
    GCS heartbeat. Lets an offline run be opened in MAVExplorer and checks the reader against
    real MAVLink. ``log_speedup`` S stamps records with a wall clock S times slower than the
    autopilots' time_boot_ms, as a GCS logging a sped-up emulator would. Returns the number of
    packets written."""
    t = np.asarray(record.t, dtype=float)
    if rate_hz is not None and t.size > 1:
        idx = np.unique(np.searchsorted(t, np.arange(t[0], t[-1] + 1e-9, 1.0 / rate_hz)))
        idx = idx[idx < t.size]
    else:
        idx = np.arange(t.size)
    vel = np.where(np.isfinite(record.v), record.v, 0.0)
    lat, lon, alt = origin.to_geodetic(record.p)
    out: list[tuple[float, int, bytes]] = []  # (time, order, packet)

    def packer(sysid: int, compid: int) -> tuple:
        mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        return mav, (lambda msg: _pack(mav, msg))

    gcs_mav, gcs_pack = packer(gcs_sysid, 190)
    for second in np.arange(t[0], t[-1] + 1e-9, 1.0):
        hb = gcs_mav.heartbeat_encode(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, 0)
        out.append((float(second), 0, gcs_pack(hb)))
    for i, sysid in enumerate(record.sysid.tolist()):
        mav, pack = packer(int(sysid), 1)
        boot0_ms = 5_000 + 370 * int(sysid)  # autopilots booted at different moments
        seen = np.flatnonzero(np.all(np.isfinite(record.p[:, i]), axis=1))
        if seen.size == 0:
            continue
        home_alt = alt[seen[0], i]
        next_second = t[0]
        for k in idx:
            if not np.all(np.isfinite(record.p[k, i])):
                continue
            tk = float(t[k])
            boot_ms = boot0_ms + round((tk - t[0]) * 1000)
            if tk >= next_second:
                next_second = tk + 1.0
                hb = mav.heartbeat_encode(2, 12, 0x81, 6 << 16, 4)  # quadrotor, PX4, armed
                out.append((tk, 1, pack(hb)))
                b = record.battery[k, i]
                pct = round(float(b)) if np.isfinite(b) else -1
                sys_status = mav.sys_status_encode(0, 0, 0, 0, 16000, -1, pct, 0, 0, 0, 0, 0, 0)
                out.append((tk, 2, pack(sys_status)))
            gpi = mav.global_position_int_encode(
                boot_ms,
                round(float(lat[k, i]) * 1e7),
                round(float(lon[k, i]) * 1e7),
                round(float(alt[k, i]) * 1e3),
                round(float(alt[k, i] - home_alt) * 1e3),
                round(float(vel[k, i, 1]) * 100),
                round(float(vel[k, i, 0]) * 100),
                round(float(-vel[k, i, 2]) * 100),
                65535,
            )
            out.append((tk, 3, pack(gpi)))
    out.sort(key=lambda r: (r[0], r[1]))
    Path(path).unlink(missing_ok=True)  # TlogWriter appends; this log is one run
    with TlogWriter(path) as w:
        for tk, _, pkt in out:
            w.write(pkt, t_us=round((epoch_s + tk / log_speedup) * 1e6))
        return w.packets


def _pack(mav: object, msg: object) -> bytes:
    """Encode with the sender's own rising sequence number."""
    packet = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return packet
