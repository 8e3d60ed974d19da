"""A tick's setpoints (velocity, or position + velocity) to many links in as few vectorised
encodes as their ids allow; what ``GroundStation.send_setpoints`` does under the hood.

``Link.send_many`` packs one pymavlink message object per vehicle; at hundreds of vehicles and
20 Hz that Python work is most of a tick. Unsigned links that share the ground station's ids are
encoded in one call (numpy's cost is mostly per call: one call for 1000 rows costs about what
one for 250 does), each link's run numbered from sequence numbers it hands out
(``Link.take_sequence``); a signed link encodes its own run (``Link.encode_setpoints``). The
packets then go out through ``Link.send_encoded``: counted, logged and routed as
``send_many``'s are.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.transport.link import Link
from gcs.link.wire.setpoints import setpoint_masks
from swarm_base.wire.codec import (
    SET_POSITION_TARGET_LOCAL_NED,
    encode_rows,
    velocity_setpoint_values,
)


def send_velocity_setpoints(
    links: Sequence[Link],
    link_ids: NDArray[np.integer],
    sysids: NDArray[np.integer],
    v_ned: NDArray[np.floating],
    time_boot_ms: int,
    p_ned: NDArray[np.floating] | None = None,
) -> None:
    """One setpoint to each vehicle ``(link_ids[i], sysids[i])``: row i of ``v_ned``
    (north/east/down m/s), with row i of ``p_ned`` as its position target where that is finite
    (the vehicle's own local NED frame); one write per link."""
    v = np.asarray(v_ned, dtype=np.float64).reshape(-1, 3)
    plain: dict[tuple[int, int], list[tuple[Link, NDArray[np.intp]]]] = {}
    for link_id in np.unique(link_ids).tolist():
        rows = np.flatnonzero(link_ids == link_id)
        link = links[link_id]
        if link.signed:
            p_rows = None if p_ned is None else p_ned[rows]
            enc = link.encode_setpoints(sysids[rows], v[rows], time_boot_ms, p_rows)
            link.send_encoded(enc.buf, enc.offsets.tolist(), sysids[rows].tolist())
        else:
            plain.setdefault((link.mav.srcSystem, link.mav.srcComponent), []).append((link, rows))
    for (src_system, src_component), group in plain.items():
        rows = np.concatenate([r for _, r in group])
        seqs = np.concatenate([link.take_sequence(len(r)) + np.arange(len(r)) for link, r in group])
        mask, p = setpoint_masks(None if p_ned is None else p_ned[rows])
        values = velocity_setpoint_values(
            time_boot_ms & 0xFFFFFFFF, sysids[rows], 0, v[rows],
            mask, mavlink.MAV_FRAME_LOCAL_NED, p,
        )  # fmt: skip
        enc = encode_rows(SET_POSITION_TARGET_LOCAL_NED, values, seqs, src_system, src_component)
        offsets = enc.offsets.tolist()
        at = 0
        for link, r in group:
            link.send_encoded(enc.buf, offsets[at : at + len(r) + 1], sysids[r].tolist())
            at += len(r)


__all__ = ["send_velocity_setpoints"]
