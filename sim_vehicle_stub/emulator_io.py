"""The emulator's command and fault plumbing: what arrives for a vehicle reaches its autopilot,
and what a vehicle says leaves on its link.

Each incoming message goes to the autopilots it is addressed to (never to its own sender, nor
to a silent vehicle); a velocity setpoint takes a shorter path from its wire fields; ArduPilot's
SETUP_SIGNING is answered here, since it rekeys the link. Replies and telemetry are packed with
each vehicle's own sequence numbers and signing, and sent in as few datagrams as fit. Faults at
run time (a cut link, a silent vehicle) are set here too.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle_stub.autopilot import Autopilot
from sim_vehicle_stub.autopilot.base import is_velocity_setpoint
from sim_vehicle_stub.endpoint import Encoder, Link, join_datagrams
from sim_vehicle_stub.faults import FaultConfig, LinkCut
from swarm_base.clock import SimClock

if TYPE_CHECKING:
    from sim_vehicle_stub.emulator_loop import EmulatorStats

log = logging.getLogger("sim_vehicle_stub")
COMPID = 1


class EmulatorIO:
    """Messages in and out of the emulated vehicles (``Emulator`` sets up the state below)."""

    clock: SimClock
    flavour: str
    faults: FaultConfig
    stats: EmulatorStats
    by_sysid: dict[int, Autopilot]
    encoders: list[Encoder]
    link_of: list[Link]
    handler_errors: int

    def _dispatch(self, link: Link, msg: Any) -> None:
        now = self.clock.now()
        target = getattr(msg, "target_system", 0)
        header = msg.get_header()
        src = (header.srcSystem, header.srcComponent)
        if target:
            if target not in link.serves:
                return
            targets = [target]
        else:
            targets = link.sysids
        target_comp = getattr(msg, "target_component", 0)
        if target_comp not in (0, COMPID):
            return
        for sysid in targets:
            if sysid == src[0]:
                continue  # our own packets echoed back by a router
            if sysid in self.faults.silent_sysids:
                continue
            ap = self.by_sysid[sysid]
            if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
                self.stats.setpoints_received += 1
            if (
                msg.get_msgId() == mavlink.MAVLINK_MSG_ID_SETUP_SIGNING
                and self.flavour == "ardupilot"
            ):
                self._send(ap, self._setup_signing(ap, link, msg))
                continue
            try:
                replies = ap.handle(msg, now, src)
            except Exception:  # a message we cannot digest must not stop the vehicle
                self.handler_errors += 1
                log.exception("vehicle %d: error handling %s", sysid, msg.get_type())
                continue
            if replies:
                self._send(ap, replies)

    def _setpoint_fields(self, link: Link, src_sysid: int, fields: tuple[Any, ...]) -> bool:
        """A SET_POSITION_TARGET_LOCAL_NED from its wire fields (``Link.setpoint_fields``):
        the common case, a velocity setpoint for one of this link's vehicles in a local frame,
        is applied as ``_dispatch`` and the autopilot would apply the message; anything else
        returns False and goes the message path."""
        target, component, frame, mask = fields[13], fields[14], fields[15], fields[12]
        if (
            target not in link.serves
            or target == src_sysid
            or component not in (0, COMPID)
            or not is_velocity_setpoint(mask, frame)
            or target in self.faults.silent_sysids
        ):
            return False
        self.stats.setpoints_received += 1
        try:
            self.by_sysid[target].velocity_setpoint(
                self.clock.now(), mask, fields[4], fields[5], fields[6], fields[10]
            )
        except Exception:  # as _dispatch: a bad setpoint must not stop the vehicle
            self.handler_errors += 1
            log.exception("vehicle %d: error handling a velocity setpoint", target)
        return True

    def _setup_signing(self, ap: Autopilot, link: Link, msg: Any) -> list[Any]:
        """ArduPilot's SETUP_SIGNING: refused while armed; otherwise the key and timestamp are
        stored and used at once (signing starts one minute above the given timestamp, against
        replays of packets sent since the last save); an all-zero key and timestamp turn signing
        off. No acknowledgement: the GCS sees the vehicle's packets arrive signed. On a shared
        link the key applies to the whole link's incoming check."""
        if ap.armed:
            return [
                ap.statustext(mavlink.MAV_SEVERITY_WARNING, "ERROR: Won't setup signing when armed")
            ]
        key = bytes(msg.secret_key)
        off = not any(key) and msg.initial_timestamp == 0
        new_key = None if off else key
        self.encoders[ap.index].set_key(new_key, msg.initial_timestamp + 60 * 100_000)
        link.set_signing_key(new_key)
        return []

    def _send(self, ap: Autopilot, msgs: list[Any]) -> None:
        self._send_packed(ap, self._pack(ap.index, msgs))

    def _pack(self, i: int, msgs: list[Any]) -> list[bytes]:
        """Vehicle ``i``'s messages as packets, numbered now (in the order they will leave)."""
        pack = self.encoders[i].pack
        return [pack(msg) for msg in msgs]

    def _send_packed(self, ap: Autopilot, packets: list[bytes]) -> None:
        if ap.sysid in self.faults.silent_sysids:
            return
        link = self.link_of[ap.index]
        for datagram in join_datagrams(packets):
            link.send(ap.sysid, datagram)

    # ------------------------------------------------------------------ faults at run time

    def cut_link(
        self, duration_s: float, sysid: int | None = None, at_s: float | None = None
    ) -> None:
        """Kill both directions for ``duration_s`` simulated seconds from ``at_s`` (default now)."""
        start = self.clock.now() if at_s is None else at_s
        self.faults.cuts.append(LinkCut(start, duration_s, sysid))

    def set_silent(self, sysid: int, silent: bool = True) -> None:
        """A silent vehicle keeps flying but neither answers nor sends anything."""
        if silent:
            self.faults.silent_sysids.add(sysid)
        else:
            self.faults.silent_sysids.discard(sysid)
