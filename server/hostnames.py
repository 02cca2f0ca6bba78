"""The names this machine answers to: its host names and the addresses of its interfaces (IPv4
by ``SIOCGIFADDR`` on each interface, IPv6 from ``/proc/net/if_inet6``), for the ``Host``
check of a console bound off loopback (:mod:`server.edge`). No third-party package: Linux's
own interfaces, read once at start-up."""

from __future__ import annotations

import contextlib
import fcntl
import ipaddress
import socket
import struct
from pathlib import Path

__all__ = ["machine_names"]

_SIOCGIFADDR = 0x8915


def _ipv4_of(name: str) -> str | None:
    """The IPv4 address of interface ``name``, or None (no address, not up)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            req = struct.pack("256s", name.encode()[:15])
            got = fcntl.ioctl(s.fileno(), _SIOCGIFADDR, req)
        except OSError:
            return None
    return socket.inet_ntoa(got[20:24])


def _ipv6() -> set[str]:
    """The IPv6 addresses of every interface (link-local ones included, without a zone)."""
    out: set[str] = set()
    with contextlib.suppress(OSError):
        for line in Path("/proc/net/if_inet6").read_text().splitlines():
            hexaddr = line.split()[0]
            if len(hexaddr) == 32:
                out.add(str(ipaddress.IPv6Address(bytes.fromhex(hexaddr))))
    return out


def machine_names() -> set[str]:
    """Lower-case host names and addresses of this machine (loopback's included)."""
    names = {"127.0.0.1", "localhost", "::1"}
    host = socket.gethostname()
    for n in (host, socket.getfqdn()):
        if n:
            names.add(n.lower())
    with contextlib.suppress(OSError):
        for info in socket.getaddrinfo(host, None):
            names.add(str(info[4][0]).split("%", 1)[0].lower())
    with contextlib.suppress(OSError):
        for _, ifname in socket.if_nameindex():
            if (a := _ipv4_of(ifname)) is not None:
                names.add(a)
    names |= _ipv6()
    return names
