"""Nothing listens beyond this machine unless asked; nothing loads code from a data file.

The live Meshcat view is checked from the kernel's own table of listening sockets
(/proc/net/tcp and tcp6), and the page is fetched from the loopback address only.
"""

from __future__ import annotations

import socket
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import torch

from controllers.ann.checkpoint import CheckpointError, load_checkpoint
from experiments.training.shards import load_shard
from simulation.scenario import ScenarioError, load_scenario
from simulation.visualization import meshcat_params, start_meshcat

LISTEN = "0A"  # TCP state LISTEN in /proc/net/tcp


def listening_addresses(port: int) -> set[str]:
    """The local addresses (as text) of sockets listening on `port`, from /proc/net/tcp{,6}."""
    out = set()
    for name, family in (("tcp", socket.AF_INET), ("tcp6", socket.AF_INET6)):
        path = Path("/proc/net") / name
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            fields = line.split()
            local, state = fields[1], fields[3]
            addr_hex, port_hex = local.split(":")
            if state != LISTEN or int(port_hex, 16) != port:
                continue
            raw = bytes.fromhex(addr_hex)
            # The kernel prints each 32-bit word in host (little-endian) order.
            raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
            out.add(socket.inet_ntop(family, raw))
    return out


def test_parser_of_proc_net_tcp_reads_a_known_socket():
    """The reader itself, on a socket bound here to 127.0.0.1 (negative control below)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert listening_addresses(port) == {"127.0.0.1"}
    assert listening_addresses(port) == set()


def test_live_view_listens_on_loopback_only_and_answers_there():
    meshcat, note = start_meshcat()
    port = meshcat.port()
    addrs = listening_addresses(port)
    assert addrs, f"nothing listens on port {port}"
    assert addrs <= {"127.0.0.1", "::1"}, f"Meshcat listens on {addrs}"
    assert note == ""
    assert meshcat.web_url() == f"http://localhost:{port}"
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as r:
        assert r.status == 200 and b"meshcat" in r.read().lower()


def test_listening_elsewhere_is_explicit_and_warned():
    """What 0.0.0.0 would listen with, read from the params: no test listens beyond
    loopback (the 0.0.0.0 bind itself is Drake's MeshcatParams.host, passed as is)."""
    params, note = meshcat_params("0.0.0.0", 7123)
    assert "warning" in note and "0.0.0.0" in note
    assert params.host == "0.0.0.0" and params.port == 7123
    assert params.web_url_pattern == "http://localhost:{port}"  # a URL that works here
    assert meshcat_params("localhost")[1] == ""
    assert meshcat_params("localhost")[0].host == "localhost"
    with pytest.raises(ValueError, match="meshcat-host"):
        start_meshcat("bad host")


class _Payload:
    """An arbitrary Python object: unpickling it could run code."""

    def __reduce__(self):
        return (print, ("this ran while loading",))


def test_checkpoint_with_a_pickled_object_is_refused(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"format_version": 1, "state_dict": {}, "meta": _Payload()}, path)
    with pytest.raises(CheckpointError, match="refused: it carries pickled Python objects"):
        load_checkpoint(path)


def test_state_shard_with_an_object_array_is_refused(tmp_path):
    path = tmp_path / "evil.npz"
    np.savez(path, s=np.array([_Payload()], dtype=object))
    with pytest.raises(ValueError, match=r"evil\.npz.*cannot read it"):
        load_shard(path)


def test_scenario_with_a_python_tag_is_refused(tmp_path):
    path = tmp_path / "evil.yaml"
    path.write_text("description: !!python/object/apply:os.system ['echo pwned']\n")
    with pytest.raises(ScenarioError, match=r"evil\.yaml"):
        load_scenario(str(path))
