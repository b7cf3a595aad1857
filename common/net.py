"""Which hosts are this machine only: the loopback test of the Meshcat host and a Ray
address."""

from __future__ import annotations

import ipaddress

LOCAL_NAME = "localhost"  # the one name taken as loopback (no name is looked up)


def is_loopback_host(host: str) -> bool:
    """Whether `host` (a name or an IP address, no port) is loopback: the name localhost, or
    an address in 127.0.0.0/8 or ::1 (an IPv4-mapped IPv6 address by its IPv4 address).
    Any other name is not: it is not looked up, so it may resolve anywhere."""
    if host == LOCAL_NAME:
        return True
    try:
        addr = ipaddress.ip_address(host)
    except ValueError:
        return False
    if isinstance(addr, ipaddress.IPv6Address) and addr.ipv4_mapped is not None:
        addr = addr.ipv4_mapped
    return addr.is_loopback
