"""Which hosts are this machine only (common.net.is_loopback_host): what decides whether the
live view warns that it listens beyond this machine, and whether a Ray driver stays on
loopback. Known answers: IPv4 loopback is all of 127.0.0.0/8 (RFC 1122 3.2.1.3), IPv6
loopback is ::1 alone (RFC 4291 2.5.3), an IPv4-mapped address (::ffff:a.b.c.d, RFC 4291
2.5.5.2) is its IPv4 address; the one name taken as loopback is localhost, no name is
looked up."""

from __future__ import annotations

import pytest

from common.net import is_loopback_host
from experiments.parallel import _is_loopback_address
from simulation.visualization import meshcat_params

LOOPBACK = ["localhost", "127.0.0.1", "127.0.0.2", "127.1.2.3", "127.255.255.255", "::1",
            "::ffff:127.0.0.2"]
NOT_LOOPBACK = ["0.0.0.0", "::", "*", "10.0.0.1", "126.255.255.255", "128.0.0.1",
                "192.0.2.1", "::2", "::ffff:10.0.0.1", "example", "localhost.example",
                "127.0.0.1.example", "Localhost2"]


@pytest.mark.parametrize("host", LOOPBACK)
def test_loopback_hosts(host):
    assert is_loopback_host(host)


@pytest.mark.parametrize("host", NOT_LOOPBACK)
def test_hosts_that_are_not_loopback(host):
    assert not is_loopback_host(host)


@pytest.mark.parametrize("host", LOOPBACK)
def test_the_live_view_on_any_loopback_host_does_not_warn(host):
    params, note = meshcat_params(host, 7123)  # nothing is started
    assert note == "" and params.host == host


@pytest.mark.parametrize("host", NOT_LOOPBACK)
def test_the_live_view_beyond_loopback_warns_naming_the_host(host):
    _, note = meshcat_params(host, 7123)
    assert note.startswith(f"warning: the Meshcat live view listens on {host}, "), note


@pytest.mark.parametrize("address, loopback", [
    ("127.0.0.1:6379", True), ("127.0.0.2:6379", True), ("localhost:6379", True),
    ("[::1]:6379", True), ("ray://127.0.0.5:10001", True),
    ("10.0.0.1:6379", False), ("[::2]:6379", False), ("head.example:6379", False),
])
def test_a_ray_address_is_loopback_by_its_host(address, loopback):
    assert _is_loopback_address(address) is loopback
