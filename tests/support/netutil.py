"""Free loopback ports chosen by the OS, so parallel test runs never collide on a fixed port."""

from __future__ import annotations

import socket

LOOPBACK = "127.0.0.1"


def _free_port(kind: int) -> int:
    """Bind to port 0 on loopback and return the port the OS picked."""
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind((LOOPBACK, 0))
        return int(sock.getsockname()[1])


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    return _free_port(socket.SOCK_DGRAM)


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    return _free_port(socket.SOCK_STREAM)


def udp_socket_on_loopback(timeout_s: float | None = None) -> socket.socket:
    """An open UDP socket on an OS-chosen loopback port: a stand-in vehicle, router or listener
    (the caller closes it; ``timeout_s`` None leaves it blocking)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((LOOPBACK, 0))
    if timeout_s is not None:
        sock.settimeout(timeout_s)
    return sock


def free_port_block(n: int, kind: str = "udp") -> int:
    """First port of n consecutive free ports (kind "udp" or "tcp"); for base-port style options.

    Tries OS-chosen starting points and checks that every port of the block binds.
    """
    if n < 1:
        raise ValueError("n must be >= 1")
    sock_kind = {"udp": socket.SOCK_DGRAM, "tcp": socket.SOCK_STREAM}[kind]
    for _ in range(200):
        base = _free_port(sock_kind)
        if base + n - 1 > 65535:
            continue
        held: list[socket.socket] = []
        try:
            for port in range(base, base + n):
                sock = socket.socket(socket.AF_INET, sock_kind)
                held.append(sock)
                sock.bind((LOOPBACK, port))
            return base
        except OSError:
            continue
        finally:
            for sock in held:
                sock.close()
    raise RuntimeError(f"no block of {n} free {kind} ports found on {LOOPBACK}")
