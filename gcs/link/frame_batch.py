"""The frames one read of a datagram link took, in arrival order, for the registry to apply at
once (sans-IO: plain lists filled by ``Link``, read by ``VehicleRegistry.handle_batch``).

Why: at 1000 vehicles a ground station hears ~45 000 packets a second, and a chain of Python
calls and per-field array stores for each one cost the loop more than everything else it does.
A read of up to 256 datagrams becomes one batch: the link checks each frame (length, CRC,
source) and keeps its header and payload bytes; the registry then counts sequence numbers and
stores positions for all of them with a few numpy operations. Other messages ride along as
pymavlink objects, in order, so their sequence numbers count in the same pass.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class FrameBatch:
    """Every frame of one read that a link took, in arrival order: its source and sequence
    number; the payload (zero-extended to the full layout) of the position messages decoded
    here; the message object of each other one (``messages``, at frame ``message_frames``)."""

    sysid: list[int] = field(default_factory=list)
    compid: list[int] = field(default_factory=list)
    seq: list[int] = field(default_factory=list)
    #: msgid -> (frame numbers, payloads) of the messages decoded from their bytes
    payloads: dict[int, tuple[list[int], list[bytes]]] = field(default_factory=dict)
    messages: list[Any] = field(default_factory=list)
    message_frames: list[int] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.seq)

    def add_frame(self, sysid: int, compid: int, seq: int) -> None:
        """A frame's source and sequence number (``Link._take_frames`` appends its position
        frames to these lists and ``payloads`` inline, as it runs for every packet)."""
        self.sysid.append(sysid)
        self.compid.append(compid)
        self.seq.append(seq)

    def add_message(self, msg: Any) -> None:
        self.message_frames.append(len(self.seq))
        self.messages.append(msg)
        header = msg.get_header()
        self.add_frame(header.srcSystem, header.srcComponent, header.seq)


__all__ = ["FrameBatch"]
