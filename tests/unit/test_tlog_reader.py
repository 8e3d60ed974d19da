"""read_tlog: real MAVLink telemetry logs (written with TlogWriter and pymavlink-encoded
packets) back into RunRecords whose metrics match the run that produced them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.results.metrics import summarize
from gcs.results.tlog import TlogError, read_tlog
from gcs.results.tlog_scan import scan_tlog
from gcs.results.tlog_writer import TlogWriter, write_record_tlog
from gcs.scenario.loading import load_scenario
from tests.support.synthetic_runs import ORIGIN, straight_run

ROOT = Path(__file__).resolve().parents[2]
BUMPS = {1: 0.3, 2: 0.2, 5: 0.5}  # sideways detours (m) so travel and real distance differ


def _within(a: float, b: float, rel: float) -> bool:
    return abs(a - b) <= rel * abs(b)


def _assert_metrics_agree(reference: dict, measured: dict, rel: float = 0.05) -> None:
    by_sysid = {v["sysid"]: v for v in measured["vehicles"]}
    assert set(by_sysid) == {v["sysid"] for v in reference["vehicles"]}
    for ref in reference["vehicles"]:
        got = by_sysid[ref["sysid"]]
        assert got["arrived"] and ref["arrived"]
        for key in ("real_distance_m", "travel_distance_m", "travel_time_s"):
            assert _within(got[key], ref[key], rel), (ref["sysid"], key, got[key], ref[key])


def test_pymavlink_reads_the_written_tlog(tmp_path: Path) -> None:
    record = straight_run(bumps=BUMPS)
    path = tmp_path / "priority.tlog"
    written = write_record_tlog(record, path, ORIGIN)
    log = mavutil.mavlink_connection(str(path))
    counts: dict[int, int] = {}
    first: dict[int, object] = {}
    total = 0
    while (msg := log.recv_match()) is not None:
        total += 1
        if msg.get_type() == "GLOBAL_POSITION_INT":
            sysid = msg.get_srcSystem()
            counts[sysid] = counts.get(sysid, 0) + 1
            first.setdefault(sysid, msg)
    assert total == written
    assert counts == {s: record.t.size for s in record.sysid.tolist()}
    lat, lon, alt = ORIGIN.to_geodetic(record.p[0, 0])
    assert first[1].lat == round(float(lat) * 1e7)
    assert first[1].lon == round(float(lon) * 1e7)
    assert abs(first[1].alt - float(alt) * 1e3) <= 1


def test_metrics_from_the_tlog_agree_with_the_run_within_5_percent(tmp_path: Path) -> None:
    """The flight hovers 2.5 s after takeoff before it sets off; the reader drops that, as
    the offline simulation starts at departure."""
    reference = straight_run(bumps=BUMPS)
    flown = straight_run(bumps=BUMPS, hover_s=2.5)
    path = tmp_path / "classic.tlog"
    write_record_tlog(flown, path, ORIGIN)
    record = read_tlog(path)
    assert record.sysid.tolist() == [1, 2, 3, 4, 5]  # the GCS (sysid 255) is not a vehicle
    assert record.method == "classic"
    assert abs(record.extra["trimmed_s"] - 2.5) <= 0.1
    _assert_metrics_agree(summarize(reference), summarize(record))
    # battery from SYS_STATUS, whole percent at 1 Hz
    assert np.nanmax(np.abs(record.battery[0] - reference.battery[0])) <= 1.0


def test_scenario_gives_routes_cruise_speeds_and_missions(tmp_path: Path) -> None:
    scenario = load_scenario(ROOT / "missions" / "paper-scenario-1")
    reference = straight_run()
    path = tmp_path / "priority.tlog"
    write_record_tlog(straight_run(hover_s=1.0), path, scenario.origin)
    record = read_tlog(path, scenario=scenario)
    assert record.mission == ["clothes", "food", "water", "medicine", "monitoring"]
    assert record.priority_rank.tolist() == [3, 3, 1, 2, 3]
    np.testing.assert_allclose(record.p[0, :, :2], reference.p[0, :, :2], atol=0.03)
    ref, got = summarize(reference), summarize(record)
    for a, b in zip(ref["vehicles"], got["vehicles"], strict=True):
        assert _within(b["real_time_s"], a["real_time_s"], 0.001)
    _assert_metrics_agree(ref, got)


def test_sped_up_emulator_logged_in_wall_time_uses_autopilot_time(tmp_path: Path) -> None:
    reference = straight_run(bumps=BUMPS)
    path = tmp_path / "demo.tlog"
    write_record_tlog(reference, path, ORIGIN, log_speedup=10.0)
    record = read_tlog(path)
    assert record.extra["time_base"] == "boot"
    _assert_metrics_agree(summarize(reference), summarize(record))
    assert read_tlog(path, time_base="log").t[-1] < record.t[-1] / 5  # wall time is 10x shorter


def test_truncated_and_corrupt_tlog_still_reads(tmp_path: Path) -> None:
    reference = straight_run(bumps=BUMPS)
    full = tmp_path / "full.tlog"
    write_record_tlog(reference, full, ORIGIN)
    data = bytearray(full.read_bytes())
    data[len(data) // 3 : len(data) // 3 + 40] = b"\x00" * 40  # a damaged stretch
    cut = tmp_path / "killed.tlog"
    cut.write_bytes(bytes(data[: int(len(data) * 0.8) + 7]))  # killed mid-record
    contents = scan_tlog(cut)
    assert contents.truncated_tail_bytes > 0
    assert contents.bad >= 1
    record = read_tlog(cut)
    assert record.extra["tlog_stats"]["truncated_tail_bytes"] > 0
    assert record.n == 5
    # what it holds: about 80 % of the run, with positions on the flown lines
    assert 0.7 * reference.t[-1] < record.t[-1] < 0.9 * reference.t[-1]
    k = record.t.size // 2
    ref_k = int(np.searchsorted(reference.t, record.t[k]))
    offset = reference.p[0, 0] - record.p[0, 0]  # frames differ by the origin only
    assert np.nanmax(np.abs(record.p[k] + offset - reference.p[ref_k])) < 0.05


def test_route_from_mission_items_seen_in_the_log(tmp_path: Path) -> None:
    record = straight_run()
    path = tmp_path / "flight.tlog"
    write_record_tlog(record, path, ORIGIN)
    start, target = record.route[0]
    mid = (start + target) / 2
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    home_alt = ORIGIN.alt_m + start[2]
    packets = [gcs.mission_count_encode(1, 1, 2, 0).pack(gcs)]
    for seq, (point, cmd) in enumerate([(mid, 16), (target, 21)]):
        lat, lon, alt = ORIGIN.to_geodetic(point)
        item = gcs.mission_item_int_encode(
            1, 1, seq, 6, cmd, 0, 1, 0, 0, 0, 0,
            round(float(lat) * 1e7), round(float(lon) * 1e7), float(alt) - home_alt, 0,
        )  # fmt: skip
        packets.append(item.pack(gcs))
    with TlogWriter(path) as w:  # appends after the flight, as a later download would
        for pkt in packets:
            w.write(pkt, t_us=1_700_000_100_000_000)
    got = read_tlog(path, origin=ORIGIN)
    assert got.route[0].shape == (3, 3)
    np.testing.assert_allclose(got.route[0][1:], np.vstack([mid, target]), atol=0.02)
    assert got.route[1].shape == (2, 3)  # no mission: start -> final position
    np.testing.assert_allclose(got.route[1][-1], record.route[1][-1], atol=0.02)


@pytest.mark.parametrize(
    "content", [b"", b"QGC WPL 110\n0\t1\t0\t16\n", bytes(range(256)) * 8], ids=str
)
def test_not_a_tlog_is_refused_with_one_line(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "x.tlog"
    path.write_bytes(content)
    with pytest.raises(TlogError) as err:
        read_tlog(path)
    assert "\n" not in str(err.value) and str(path) in str(err.value)


def test_missing_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(TlogError, match="no such file"):
        read_tlog(tmp_path / "absent.tlog")


def test_mavlink1_and_signed_packets_are_read(tmp_path: Path) -> None:
    """Logs of other GCSs: MAVLink 1 framing, and MAVLink 2 signed packets (no key needed to
    read them); a vehicle silent for 3 s is NaN over the gap, not interpolated across it."""
    record = straight_run()
    path = tmp_path / "other-gcs.results.tlog"
    v1 = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    signed = mavlink.MAVLink(None, srcSystem=8, srcComponent=1)
    signed.signing.secret_key = bytes(range(32))
    signed.signing.link_id = 1
    signed.signing.timestamp = 1
    signed.signing.sign_outgoing = True
    lat, lon, alt = ORIGIN.to_geodetic(record.p)
    with TlogWriter(path) as w:
        for k, tk in enumerate(record.t):
            stamp = round((1_700_000_000 + tk) * 1e6)
            for i, (mav, v1_only) in enumerate([(v1, True), (signed, False)]):
                if i == 1 and 5.0 <= tk < 8.0:
                    continue  # vehicle 8 silent
                msg = mav.global_position_int_encode(
                    round(tk * 1000), round(float(lat[k, i]) * 1e7), round(float(lon[k, i]) * 1e7),
                    round(float(alt[k, i]) * 1e3), 0, 0, 0, 0, 65535,
                )  # fmt: skip
                w.write(msg.pack(mav, force_mavlink1=v1_only), t_us=stamp)
                mav.seq = (mav.seq + 1) % 256
    raw = path.read_bytes()
    assert raw[8] == 0xFE  # first packet is MAVLink 1
    got = read_tlog(path, origin=ORIGIN, trim_start=False, smooth_s=0)
    assert got.sysid.tolist() == [7, 8]
    assert got.extra["tlog_stats"]["bad"] == 0
    np.testing.assert_allclose(got.p[:, 0, :2], record.p[:, 0, :2], atol=0.02)
    silent = (got.t > 4.96) & (got.t < 7.99)  # last sample before at 4.95, next at 8.0
    assert np.isnan(got.p[silent, 1]).all()
    assert np.isfinite(got.p[~silent, 1]).all()
    # velocity was left at zero by this "autopilot": derived from the positions instead
    moving = (got.t > 1.0) & (got.t < 15.0)
    assert np.median(np.linalg.norm(got.v[moving, 0], axis=1)) == pytest.approx(
        np.linalg.norm(record.v[5, 0]), rel=0.1
    )
