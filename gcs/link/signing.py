"""MAVLink 2 message signing for a ground-station link.

A link signs everything it sends once a key is set. The 48-bit signing timestamp (10 µs units
since 2015-01-01 UTC) must rise strictly on a link, also across restarts, or a vehicle's replay
protection rejects us; so the last timestamp used can be persisted to a small file and the next
start continues above it.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

#: Seconds from the UNIX epoch to 2015-01-01T00:00:00Z, the MAVLink signing epoch.
SIGNING_EPOCH_UNIX_S = 1_420_070_400
KEY_LEN = 32


class SigningKeyError(ValueError):
    """A signing key that is not 32 bytes of hex (one-line message)."""


def parse_signing_key(text: str) -> bytes:
    """Hex text (64 hex digits, optional ``0x``) -> the 32-byte secret key."""
    cleaned = text.strip().lower().removeprefix("0x")
    try:
        key = bytes.fromhex(cleaned)
    except ValueError:
        raise SigningKeyError(
            f"signing key: expected {2 * KEY_LEN} hex digits, got non-hex text"
        ) from None
    if len(key) != KEY_LEN:
        raise SigningKeyError(
            f"signing key: expected {2 * KEY_LEN} hex digits ({KEY_LEN} bytes), got {len(cleaned)}"
        )
    return key


def timestamp_now() -> int:
    """The current signing timestamp (10 µs units since 2015-01-01 UTC)."""
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * 100_000)


def load_timestamp(path: Path | None) -> int:
    """Last persisted timestamp, or 0 when there is none (or the file is unreadable)."""
    if path is None:
        return 0
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return 0


def save_timestamp(path: Path | None, value: int) -> None:
    """Persist the timestamp atomically (write a temp file, then rename)."""
    if path is None:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(f"{int(value)}\n")
    tmp.replace(path)


def enable_signing(
    mav: Any,
    key: bytes,
    link_id: int,
    state_path: Path | None = None,
    accept_unsigned: frozenset[int] = frozenset(),
) -> None:
    """Sign all outgoing packets of ``mav`` and reject incoming ones not signed with ``key``.

    ``accept_unsigned`` lists message ids still accepted without a signature (none by default:
    the GCS drops all unsigned telemetry when signing is on).
    """
    if len(key) != KEY_LEN:
        raise SigningKeyError(f"signing key must be {KEY_LEN} bytes, got {len(key)}")
    mav.signing.secret_key = bytes(key)
    mav.signing.link_id = int(link_id) & 0xFF
    mav.signing.timestamp = max(timestamp_now(), load_timestamp(state_path) + 1)
    mav.signing.sign_outgoing = True
    allowed = frozenset(accept_unsigned)
    mav.signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id in allowed


def signing_counters(mav: Any) -> dict[str, int]:
    """pymavlink's signing counters for one link, for diagnostics."""
    s = mav.signing
    return {
        "good_signatures": s.goodsig_count,
        "bad_signatures": s.badsig_count,
        "unsigned_accepted": s.unsigned_count,
        "rejected": s.reject_count,
    }


__all__ = [
    "SIGNING_EPOCH_UNIX_S",
    "SigningKeyError",
    "enable_signing",
    "load_timestamp",
    "parse_signing_key",
    "save_timestamp",
    "signing_counters",
    "timestamp_now",
]
