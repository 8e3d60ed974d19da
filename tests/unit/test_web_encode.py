"""The web map's pure parts: the compact whole-swarm frame, the scene, the token and address
rules. No sockets, no browser."""

from __future__ import annotations

import hmac
import json

import numpy as np
import pytest

from gcs.swarm.frame import FlightFrame
from gcs.web import access
from gcs.web.access import WebAddressError, parse_web_address, token_ok
from gcs.web.encode import (
    ARMED,
    FILTER,
    HARD,
    LOST,
    closest_pair,
    decode_frame,
    encode_frame,
    scene_dict,
)


def _frame(n: int, seed: int = 0) -> FlightFrame:
    rng = np.random.default_rng(seed)
    yields = np.array([[1, 0], [2, 0]], dtype=np.intp) if n >= 3 else np.zeros((0, 2), np.intp)
    return FlightFrame(
        t=12.3456,
        p=rng.uniform(-50, 50, (n, 3)),
        v=rng.uniform(-2, 2, (n, 3)),
        phase=["flying"] * (n - 1) + ["lost"],
        mode=["OFFBOARD"] * (n - 1) + ["AUTO.LOITER"],
        battery=rng.uniform(10, 100, n),
        link_pct=np.full(n, 100.0),
        armed=np.ones(n, dtype=bool),
        order=np.arange(n)[::-1].copy(),
        yields=yields,
        filter_active=np.arange(n) == 0,
        hard=np.arange(n) == 1,
        lost=np.arange(n) == n - 1,
        late_ticks=2,
        method="priority",
    )


def test_one_message_for_the_whole_swarm_reads_back_to_the_centimetre() -> None:
    f = _frame(7)
    text = encode_frame(f, seq=4)
    msg = json.loads(text)
    assert msg["k"] == "f" and msg["seq"] == 4 and msg["m"] == "priority"
    assert " " not in text  # compact separators
    rows = decode_frame(text)
    assert len(rows) == 7
    for i, row in enumerate(rows):
        assert np.allclose(row["p"], f.p[i], atol=0.005)
        assert np.allclose(row["v"], f.v[i], atol=0.005)
        assert row["order"] == int(f.order[i])
    assert [r["yields_to"] for r in rows[:3]] == [[], [0], [0]]
    assert rows[0]["flags"] & FILTER and not rows[0]["flags"] & HARD
    assert rows[1]["flags"] & HARD and rows[1]["flags"] & ARMED
    assert rows[6]["flags"] & LOST and rows[6]["phase"] == "lost"
    assert rows[6]["mode"] == "AUTO.LOITER" and rows[0]["mode"] == "OFFBOARD"
    # repeated strings travel once per message, as a table
    assert sorted(msg["mos"]) == ["AUTO.LOITER", "OFFBOARD"]
    assert msg["late"] == 2 and msg["t"] == 12.346


def test_frame_has_no_per_vehicle_keys_and_stays_small_at_200() -> None:
    text = encode_frame(_frame(200))
    assert text.count('"p"') == 1  # columns, not one object per vehicle
    assert len(text) < 20_000, len(text)


def test_unknown_values_are_null_not_nan() -> None:
    f = _frame(4)
    p = f.p.copy()
    p[2] = np.nan
    bat = f.battery.copy()
    bat[0] = np.nan
    frame = FlightFrame(**{**f.__dict__, "p": p, "battery": bat})
    text = encode_frame(frame)  # allow_nan=False would raise on a NaN
    msg = json.loads(text)
    assert msg["p"][6:9] == [None, None, None]
    assert msg["b"][0] is None


def test_closest_pair_matches_brute_force() -> None:
    rng = np.random.default_rng(3)
    p = rng.uniform(0, 20, (60, 3))
    p[7] = np.nan  # an unknown position is left out
    d, i, j = closest_pair(p)  # type: ignore[misc]
    known = [k for k in range(60) if k != 7]
    best = min((float(np.linalg.norm(p[a] - p[b])), a, b) for a in known for b in known if a < b)
    assert (i, j) == best[1:] and d == pytest.approx(best[0])
    assert closest_pair(p[:1]) is None
    msg = json.loads(encode_frame(FlightFrame(**{**_frame(60).__dict__, "p": p})))
    assert msg["sep"][1:] == [i, j]


def test_scene_carries_routes_fence_and_page_mode() -> None:
    scene = scene_dict(
        name="s",
        methods=["classic", "priority"],
        sysids=[1, 2],
        missions=["food", "water"],
        ranks=[2, 1],
        routes=[np.array([[0, 0, 1], [1, 2, 1]]), np.array([[3, 3, 1], [0, 0, 1.5]])],
        geofence=(np.array([-1, -1, 0]), np.array([4, 4, 3])),
        safe_m=0.5,
        collision_m=0.15,
        origin=(47.0, 8.0),
        mode="replay",
    )
    json.dumps(scene, allow_nan=False)
    assert scene["vehicles"][1]["route"] == [3, 3, 1, 0, 0, 1.5]
    assert scene["fence"] == [[-1, -1, 0], [4, 4, 3]]
    assert scene["control"] is False and scene["tiles"] is None  # both off by default


def test_token_check_is_exact_and_constant_time(monkeypatch: pytest.MonkeyPatch) -> None:
    token = access.new_token()
    assert len(token) >= 20 and token != access.new_token()
    calls = []
    real = hmac.compare_digest

    def spy(a: bytes, b: bytes) -> bool:
        calls.append((a, b))
        return real(a, b)

    monkeypatch.setattr(access.hmac, "compare_digest", spy)
    assert token_ok(token, token)
    assert not token_ok(token[:-1] + ("A" if token[-1] != "A" else "B"), token)
    assert not token_ok("", token)
    assert calls, "the token must be compared with hmac.compare_digest"
    assert not token_ok(None, token)
    assert not token_ok(token, None)  # control off: nothing is accepted
    assert not token_ok("", "")


def test_web_address() -> None:
    a = parse_web_address("8080")
    assert (a.host, a.port, a.loopback) == ("127.0.0.1", 8080, True)
    assert parse_web_address("localhost:0").loopback
    b = parse_web_address("0.0.0.0:9000")
    assert (b.host, b.port, b.loopback) == ("0.0.0.0", 9000, False)
    assert parse_web_address("[::1]:81").host == "::1"
    for bad in ("", "host:", "abc", "1:99999"):
        with pytest.raises(WebAddressError):
            parse_web_address(bad)
