"""MAVLink 2 message signing for a ground-station link.

A link signs everything it sends once a key is set. The 48-bit signing timestamp (10 µs units
since 2015-01-01 UTC) must rise strictly on a link, also across restarts, or a vehicle's replay
protection rejects us; so the last timestamp used is persisted to a small file per key and link
(by the link itself, while it sends) and the next start continues above it.

Incoming signatures are checked HMAC first by ``SignatureVerifier`` (shared with the emulator),
never by pymavlink's own timestamp-first check, so one forged packet cannot lock a vehicle out.
``signing_trouble`` turns the verifier's per-sysid counts into the reason a vehicle seems mute.
"""

from __future__ import annotations

import hashlib
import os
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from swarm_base.wire.signature import SignatureVerifier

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


def default_state_dir() -> Path:
    """Where signing timestamps live: ``$SWARM_GCS_STATE_DIR``, else the XDG state dir."""
    named = os.environ.get("SWARM_GCS_STATE_DIR")
    if named:
        return Path(named)
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "swarm-gcs"


def key_fingerprint(key: bytes) -> str:
    """A short name for a key that does not reveal it (state file names, messages)."""
    return hashlib.sha256(b"swarm-gcs signing key\0" + bytes(key)).hexdigest()[:12]


def state_path_for(key: bytes, link_id: int, state_dir: str | Path | None = None) -> Path:
    """The timestamp file of one link signing with ``key``: one per key, so two keys in turn
    never make each other's timestamps look old, and one per link id (its own stream)."""
    root = Path(state_dir) if state_dir is not None else default_state_dir()
    return root / f"signing-{key_fingerprint(key)}-link{int(link_id)}.txt"


def enable_signing(
    mav: Any,
    key: bytes,
    link_id: int,
    state_path: Path | None = None,
    accept_unsigned: frozenset[int] = frozenset(),
) -> SignatureVerifier:
    """Sign all outgoing packets of ``mav`` and reject incoming ones not signed with ``key``.

    ``accept_unsigned`` lists message ids still accepted without a signature (none by default:
    the GCS drops all unsigned telemetry when signing is on). Returns the verifier, whose
    per-sysid counts say who sent what that was refused.
    """
    if len(key) != KEY_LEN:
        raise SigningKeyError(f"signing key must be {KEY_LEN} bytes, got {len(key)}")
    verifier = SignatureVerifier(bytes(key))
    verifier.install(mav)
    mav.signing.link_id = int(link_id) & 0xFF
    mav.signing.timestamp = max(
        mav.signing.timestamp, timestamp_now(), load_timestamp(state_path) + 1
    )
    mav.signing.sign_outgoing = True
    allowed = frozenset(accept_unsigned)
    mav.signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id in allowed
    return verifier


def signing_counters(mav: Any) -> dict[str, int]:
    """pymavlink's signing counters for one link, for diagnostics."""
    s = mav.signing
    return {
        "good_signatures": s.goodsig_count,
        "bad_signatures": s.badsig_count,
        "unsigned_accepted": s.unsigned_count,
        "rejected": s.reject_count,
    }


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def signing_trouble(
    verifier: SignatureVerifier | None,
    signed_unverified: dict[int, int],
    sysids: Iterable[int] | None = None,
) -> list[str]:
    """Why vehicles may seem mute, from one link's signing counts: one phrase per sysid.

    ``verifier`` is the link's (None when we have no key); ``signed_unverified`` counts signed
    heartbeats per sysid that arrived while we had no key. ``sysids`` limits it to those.
    """
    wanted = None if sysids is None else set(sysids)
    out: list[str] = []
    if verifier is not None:
        for sysid in sorted(verifier.peers):
            a = verifier.peers[sysid]
            if wanted is not None and sysid not in wanted:
                continue
            if a.heartbeats_unsigned and a.good == 0:
                out.append(
                    f"vehicle {sysid} answers, but its packets are unsigned "
                    f"({_plural(a.heartbeats_unsigned, 'heartbeat')} refused): it has no "
                    "signing key (provision it with `gcs signing setup`, or fly without "
                    "--signing-key)"
                )
            elif a.heartbeats_bad_signature and a.good == 0:
                out.append(
                    f"vehicle {sysid} answers, but its packets are signed with another key "
                    f"({_plural(a.heartbeats_bad_signature, 'heartbeat')} with a bad signature)"
                )
            elif a.replayed or a.stale_new_stream:
                out.append(
                    f"vehicle {sysid}: {a.replayed + a.stale_new_stream} correctly signed "
                    "packet(s) refused as replays (timestamp not rising, or a new stream more "
                    "than a minute old)"
                )
    else:
        for sysid in sorted(signed_unverified):
            if wanted is not None and sysid not in wanted:
                continue
            out.append(
                f"vehicle {sysid} signs its packets "
                f"({_plural(signed_unverified[sysid], 'signed heartbeat')}), but this GCS has "
                "no signing key, so the vehicle ignores our unsigned commands (use --signing-key)"
            )
    return out


__all__ = [
    "SIGNING_EPOCH_UNIX_S",
    "SigningKeyError",
    "default_state_dir",
    "enable_signing",
    "key_fingerprint",
    "load_timestamp",
    "parse_signing_key",
    "save_timestamp",
    "signing_counters",
    "signing_trouble",
    "state_path_for",
    "timestamp_now",
]
