"""The X.25 CRC (CRC-16/MCRF4XX) of many MAVLink packets at once, in numpy.

Split from ``swarm_base.wire.codec``, which checks and writes every packet's CRC with these: one
table lookup per byte step for all packets still that long, so the Python work is per byte
position, not per packet. That costs ~150 us however few the packets are (two numpy calls per
byte position), so below ``ROW_CRC_MAX`` packets ``crc_rows`` calls pymavlink's C CRC
(``fastcrc``, which it requires) once per packet instead: 6 us for 10 setpoints, 90 for 250.
"""

from __future__ import annotations

import numpy as np
from fastcrc.crc16 import mcrf4xx
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import ArrayLike, NDArray

#: up to this many packets one C call per packet beats the column steps (measured: 1000
#: setpoints take 360 us one by one, 300 us by columns; 500 take 180 and 215)
ROW_CRC_MAX = 640


def _step_table() -> NDArray[np.uint16]:
    """One X.25 (CRC-16/MCRF4XX) byte step as a table: with x = crc ^ byte, crc' = STEP[x].
    A byte only touches the low 8 bits of x, so x holds all that the step depends on."""
    t = np.arange(256, dtype=np.uint32)
    t ^= (t << 4) & 0xFF
    low = ((t << 8) ^ (t << 3) ^ (t >> 4)) & 0xFFFF
    x = np.arange(65536, dtype=np.uint32)
    return ((x >> 8) ^ low[x & 0xFF]).astype(np.uint16)


CRC_STEP = _step_table()


def crc_columns(
    cols: NDArray[np.uint8], lengths: NDArray[np.int64], extra: ArrayLike
) -> NDArray[np.uint16]:
    """X.25 CRC of each column's first ``lengths[i]`` bytes, then the byte ``extra[i]``.

    ``cols`` is (max_len, n): one packet's bytes down a column, columns sorted by falling
    length, so byte step c works on a prefix of the columns (two numpy calls per step, and
    each step touches only the packets still that long)."""
    n = cols.shape[1]
    crc = np.full(n, 0xFFFF, dtype=np.uint16)
    if n == 0:
        return crc
    still = np.searchsorted(-lengths, -np.arange(int(lengths[0])), side="left")
    for c, k in enumerate(still.tolist()):
        head = crc[:k]
        head ^= cols[c, :k]
        CRC_STEP.take(head, out=head, mode="clip")  # indices are uint16: always in range
    return CRC_STEP[crc ^ np.asarray(extra, dtype=np.uint16)]


def crc_rows(
    mat: NDArray[np.uint8], start: int, ends: NDArray[np.int64], extra: int
) -> NDArray[np.uint16]:
    """X.25 CRC of each row's bytes ``start .. ends[i]-1``, then the byte ``extra``, one C
    call pair per row (see ``ROW_CRC_MAX``)."""
    width = mat.shape[1]
    raw = mat.tobytes()
    tail = bytes((extra,))
    crcs = [
        mcrf4xx(tail, mcrf4xx(raw[base + start : base + end]))
        for base, end in zip(range(0, len(raw), width), ends.tolist(), strict=False)
    ]
    return np.array(crcs, dtype=np.uint16)


def crc_spans(
    data: NDArray[np.uint8], starts: NDArray[np.int64], lengths: NDArray[np.int64], extra: ArrayLike
) -> NDArray[np.uint16]:
    """X.25 CRC of ``data[starts[i]:starts[i] + lengths[i]]`` then ``extra[i]``, for every i
    (``data`` must reach ``max(lengths)`` past every start: pad it with zeros)."""
    out = np.empty(starts.size, dtype=np.uint16)
    if starts.size == 0:
        return out
    order = np.argsort(-lengths, kind="stable")
    width = max(int(lengths[order[0]]), 1)
    cols = np.ascontiguousarray(sliding_window_view(data, width)[starts[order]].T)
    out[order] = crc_columns(cols, lengths[order], np.broadcast_to(extra, starts.shape)[order])
    return out


__all__ = ["CRC_STEP", "ROW_CRC_MAX", "crc_columns", "crc_rows", "crc_spans"]
