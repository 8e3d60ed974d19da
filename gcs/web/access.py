"""Who may reach the page and who may command through it.

The page binds to loopback unless told otherwise, and control from it is off by default. With
control on, every command carries a random token printed at start-up; it is compared in
constant time so response timing does not leak how much of a guess was right.
"""

from __future__ import annotations

import hmac
import ipaddress
import secrets
from dataclasses import dataclass

DEFAULT_HOST = "127.0.0.1"
TOKEN_HEADER = "X-GCS-Token"


class WebAddressError(ValueError):
    """``--web`` is not ``[HOST:]PORT``."""


@dataclass(frozen=True)
class WebAddress:
    host: str
    port: int  # 0: the OS picks a free one

    @property
    def loopback(self) -> bool:
        if self.host == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False


def parse_web_address(text: str) -> WebAddress:
    """``8080`` -> 127.0.0.1:8080, ``HOST:8080`` -> HOST:8080 (``[v6]:PORT`` for IPv6)."""
    text = text.strip()
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host, port_text = DEFAULT_HOST, text
    host = host.strip("[]") or DEFAULT_HOST
    try:
        port = int(port_text)
    except ValueError:
        raise WebAddressError(f"--web must be [HOST:]PORT, got {text!r}") from None
    if not 0 <= port <= 65535:
        raise WebAddressError(f"--web port must be 0..65535, got {port}")
    return WebAddress(host, port)


def new_token() -> str:
    """A fresh control token (128 bits, URL-safe)."""
    return secrets.token_urlsafe(16)


def token_ok(given: str | None, expected: str | None) -> bool:
    """True only when control is on (``expected``) and ``given`` matches it exactly.

    ``hmac.compare_digest`` takes the same time wherever the first wrong character is."""
    if not expected or given is None:
        return False
    return hmac.compare_digest(given.encode("utf-8"), expected.encode("utf-8"))
