"""The emulator's numpy-packed GLOBAL_POSITION_INT and LOCAL_POSITION_NED are byte for byte the
packets its per-message builders make through pymavlink, for both flavours, with each flavour's
estimate errors (noise, altitude bias, EKF origin) and velocity bias, over randomized states,
sysids, boot times and sequence numbers."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_vehicle_stub.autopilot import make_autopilot
from sim_vehicle_stub.endpoint import Encoder
from sim_vehicle_stub.estimate import (
    ARDUPILOT_ESTIMATE,
    EXACT_ESTIMATE,
    PX4_ESTIMATE,
    EstimateModel,
)
from sim_vehicle_stub.fast_telemetry import (
    GLOBAL_POSITION_INT,
    LOCAL_POSITION_NED,
    global_position_int_fields,
    local_position_ned_fields,
    pack_rows,
)
from sim_vehicle_stub.telemetry import BUILDERS, TelemetryScheduler
from sim_vehicle_stub.world import GeoRef, World

REF = (47.397742, 8.545594, 488.0)
N = 7


@settings(max_examples=40, deadline=None)
@given(
    flavour=st.sampled_from(["px4", "ardupilot"]),
    estimate=st.sampled_from([EXACT_ESTIMATE, ARDUPILOT_ESTIMATE, PX4_ESTIMATE]),
    seed=st.integers(0, 2**31 - 1),
    now=st.floats(0.0, 5e6),
    steps=st.integers(0, 30),
)
def test_packed_rows_equal_pymavlink(
    flavour: str, estimate: EstimateModel, seed: int, now: float, steps: int
) -> None:
    rng = np.random.default_rng(seed)
    homes = np.column_stack(
        [
            REF[0] + rng.uniform(-0.01, 0.01, N),
            REF[1] + rng.uniform(-0.01, 0.01, N),
            REF[2] + rng.uniform(-50, 50, N),
        ]
    )
    world = World(
        GeoRef(*REF),
        homes,
        rng.uniform(5, 100, N),
        rng.uniform(-7, 7, N),  # headings past +-2 pi: the modulo must match too
        estimate=estimate,
        seed=seed,
    )
    world.fleet.p += rng.uniform(-300, 300, (N, 3))
    world.fleet.v[:] = rng.uniform(-12, 12, (N, 3))
    world.velocity_bias[:] = rng.uniform(-0.6, 0.6, (N, 3))
    for _ in range(steps):
        world.estimate.step(0.01)
    telemetry = TelemetryScheduler(N, flavour, 0.0)
    sysids = rng.choice(np.arange(1, 256), N, replace=False)
    aps = [
        make_autopilot(flavour, i, int(sysids[i]), world, telemetry, float(rng.uniform(0, now)), 0)
        for i in range(N)
    ]
    seqs = rng.integers(0, 256, N)
    rows = np.arange(N)
    boot_s = np.array([ap.boot_s for ap in aps])
    for spec, fields in (
        (GLOBAL_POSITION_INT, global_position_int_fields(world, rows, boot_s, now, flavour)),
        (LOCAL_POSITION_NED, local_position_ned_fields(world, rows, boot_s, now)),
    ):
        packed = pack_rows(spec, fields, sysids, seqs, 1)
        for i, ap in enumerate(aps):
            ap._now = now  # what tick()/handle() set before a builder runs
            enc = Encoder(ap.sysid, 1, None)
            enc.mav.seq = int(seqs[i])
            expected = enc.pack(BUILDERS[spec.msgid](ap, now))
            assert packed[i] == expected, (spec.name, i)
