"""Connection strings (udpin/udpout/tcp/serial) parsed into endpoints, with one-line errors."""

from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass

_HOST_RE = re.compile(r"^[A-Za-z0-9]([A-Za-z0-9.-]*[A-Za-z0-9])?$")


_KINDS = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcp": "tcp", "tcpout": "tcp"}


class ConnectionStringError(ValueError):
    """A malformed connection string (one-line message naming what is wrong)."""


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string."""

    kind: str  # "udpin" | "udpout" | "tcp" | "serial"
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0
    text: str = ""
    #: UDP only (``?coalesce=BYTES``): packets to one address in one write share datagrams of
    #: up to this many bytes, for a router or mesh radio that carries many vehicles (both
    #: autopilots parse a datagram as a byte stream); 0: one packet per datagram
    coalesce_bytes: int = 0

    def __str__(self) -> str:
        return self.text or (
            f"{self.kind}:{self.device}:{self.baud}"
            if self.kind == "serial"
            else f"{self.kind}:{self.host}:{self.port}"
        )


def _parse_port(text: str, field: str, original: str) -> int:
    if not text.isdigit():
        raise ConnectionStringError(f"connection {original!r}: {field} {text!r} is not a number")
    value = int(text)
    if field == "port" and not 1 <= value <= 65535:
        raise ConnectionStringError(f"connection {original!r}: port {value} is not in 1..65535")
    if field == "baud rate" and value <= 0:
        raise ConnectionStringError(f"connection {original!r}: baud rate must be positive")
    return value


def _check_host(host: str, original: str) -> str:
    try:
        ipaddress.ip_address(host)
        return host
    except ValueError:
        pass
    if not _HOST_RE.match(host):
        raise ConnectionStringError(f"connection {original!r}: {host!r} is not a host name or IP")
    if all(label.isdigit() for label in host.split(".")):  # all digits: meant as an IPv4
        raise ConnectionStringError(f"connection {original!r}: {host!r} is not an IPv4 address")
    return host


def parse_connection_string(text: str) -> Endpoint:
    """``udpin:0.0.0.0:14540`` etc. -> ``Endpoint``; ``ConnectionStringError`` when malformed."""
    original = text
    text = text.strip()
    scheme, sep, rest = text.partition("://")
    if not sep:
        scheme, sep, rest = text.partition(":")
    if not sep or not scheme:
        raise ConnectionStringError(
            f"connection {original!r}: expected KIND:HOST:PORT or serial:DEVICE:BAUD "
            "(KIND is udpin, udpout or tcp)"
        )
    scheme = scheme.lower()
    if scheme == "serial":
        device, sep, baud = rest.rpartition(":")
        if not sep or not device:
            raise ConnectionStringError(
                f"connection {original!r}: expected serial:DEVICE:BAUD "
                "(e.g. serial:/dev/ttyUSB0:57600)"
            )
        return Endpoint(
            "serial", device=device, baud=_parse_port(baud, "baud rate", original), text=original
        )
    if scheme not in _KINDS:
        raise ConnectionStringError(
            f"connection {original!r}: unknown kind {scheme!r} (use udpin, udpout, tcp or serial)"
        )
    kind = _KINDS[scheme]
    rest, _, query = rest.partition("?")
    coalesce = _udp_options(query, original) if query else 0
    host, sep, port = rest.rpartition(":")
    if not sep:
        raise ConnectionStringError(f"connection {original!r}: missing ':PORT'")
    if not host:
        if kind != "udpin":
            raise ConnectionStringError(f"connection {original!r}: missing host before ':PORT'")
        host = "0.0.0.0"
    return Endpoint(
        kind,
        host=_check_host(host, original),
        port=_parse_port(port, "port", original),
        text=original,
        coalesce_bytes=coalesce if kind != "tcp" else _no_options(original),
    )


#: the largest UDP payload over IPv4
MAX_DATAGRAM = 65507


def _udp_options(query: str, original: str) -> int:
    """The ``?key=value&...`` options of a UDP connection string; only ``coalesce``."""
    coalesce = 0
    for item in query.split("&"):
        key, sep, value = item.partition("=")
        if key != "coalesce" or not sep:
            raise ConnectionStringError(
                f"connection {original!r}: unknown option {item!r} (UDP links take coalesce=BYTES)"
            )
        if not value.isdigit() or not 0 <= int(value) <= MAX_DATAGRAM:
            raise ConnectionStringError(
                f"connection {original!r}: coalesce={value!r} is not a byte count 0..{MAX_DATAGRAM}"
            )
        coalesce = int(value)
    return coalesce


def _no_options(original: str) -> int:
    if "?" in original:
        raise ConnectionStringError(
            f"connection {original!r}: options (?...) apply to UDP links only"
        )
    return 0
