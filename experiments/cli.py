"""The flags every `run.py` command shares, so each spells and means them the same way.

    --out DIR            output folder
    --quiet              no progress bars (alias --no-progress)
    --no-meshcat         do not start Meshcat (accepted by every command; a command that
                         never starts Meshcat says so in its help)
    --meshcat-host HOST  the interface the live view listens on (default: this machine only)
    --set KEY=VALUE      override a scenario key (repeatable)
    --workers N          worker processes of a batch job
    --backend local|ray  where a batch job runs;  --address ADDR  a Ray cluster to join
    --seed S             a command's seed: one 32-bit word, [0, 2^32) (common.seeds)

Every flag is checked by its `type=` validator before a command starts any work: a bad value
is exit 2 with argparse's `error: argument --flag: ...` naming the flag, the value and the
limit. Output folders are probed by creating them (and a file in them) and removing what
the probe made, so a folder that cannot be written is refused up front, not after the run.
"""

from __future__ import annotations

import argparse
import ipaddress
import math
import os
import socket
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from common.seeds import SEED_LIMIT

LOCAL_HOST = "localhost"
MAX_WORKERS = 1024  # --workers above this is refused; the local pool uses at most the CPUs
MAX_TASKS = 100_000  # tasks / patterns / trials of a command that holds its results in memory
MAX_STEPS = 100_000  # frames of a rollout, epochs, DAgger rounds


def int_in(lo: int, hi: int) -> Callable[[str], int]:
    """argparse type: an integer in [lo, hi]."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be in [{lo}, {hi}], got {v}")
        return v
    parse.__name__ = "integer"
    return parse


def float_in(lo: float, hi: float, lo_open: bool = False) -> Callable[[str], float]:
    """argparse type: a finite number in [lo, hi] ((lo, hi] with lo_open)."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        ok = math.isfinite(v) and (lo < v if lo_open else lo <= v) and v <= hi
        if not ok:
            raise argparse.ArgumentTypeError(
                f"must be a finite number in {'(' if lo_open else '['}{lo:g}, {hi:g}], "
                f"got {text!r}")
        return v
    parse.__name__ = "number"
    return parse


def seed_arg(text: str) -> int:
    """argparse type of --seed: an integer in [0, 2^32), one 32-bit word (common.seeds:
    numpy would split a larger seed into words that alias another stream)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 0 <= v < SEED_LIMIT:
        raise argparse.ArgumentTypeError(f"must be in [0, 2^32), got {v}")
    return v


def workers_arg(text: str) -> int:
    """argparse type of --workers: 1..MAX_WORKERS (the local pool caps it at the CPUs)."""
    return int_in(1, MAX_WORKERS)(text)


def _probe_dir(path: Path, attempts: int = 3) -> None:
    """Create `path` (and its missing parents) and a file in it, then remove what was made;
    OSError if that cannot be done. Two runs may probe one new folder at once (a batch of
    commands with one default --out): a folder another probe made is used and left to it, and
    a folder its cleanup removed underneath this one is probed again."""
    for attempt in range(attempts):
        try:
            return _probe_once(path.absolute())
        except FileNotFoundError:  # a folder removed underneath by another probe's cleanup
            if attempt == attempts - 1:
                raise


def _probe_once(path: Path) -> None:
    missing = []
    p = path
    while not p.exists() and not p.is_symlink():
        missing.append(p)
        p = p.parent
    if not p.is_dir():
        raise NotADirectoryError(f"{p} is not a directory")
    made = []  # only what this call made is removed: another run may probe the same folder
    try:
        for d in reversed(missing):
            try:
                d.mkdir()
                made.append(d)
            except FileExistsError:  # made meanwhile by another process
                if not d.is_dir():
                    raise
        fd, probe = tempfile.mkstemp(dir=path, prefix=".write-probe-")
        os.close(fd)
        os.unlink(probe)
    finally:
        for d in reversed(made):
            try:
                d.rmdir()
            except OSError:
                pass


def out_dir_arg(text: str) -> str:
    """argparse type of --out: a folder this process can create and write (probed)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a folder, got an empty path")
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} exists and is not a folder")
    try:
        _probe_dir(path)
    except OSError as e:
        raise argparse.ArgumentTypeError(
            f"cannot write a folder at {text} ({e.strerror or e})") from None
    return text


def out_file_arg(text: str) -> str:
    """argparse type of a file to write (e.g. --install): its folder must be writable."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a folder, expected a file path")
    try:
        _probe_dir(path.parent)
    except OSError as e:
        raise argparse.ArgumentTypeError(
            f"cannot write {text} ({e.strerror or e})") from None
    return text


def yaml_file_arg(text: str) -> str:
    """argparse type of a YAML config: an existing file that parses to a mapping, without
    duplicate keys (the message names the file and line)."""
    from common.yaml_check import YamlError, check_yaml_mapping

    path = Path(text)
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{text} is not a file")
    try:
        check_yaml_mapping(path.read_text(), str(path))
    except OSError as e:
        raise argparse.ArgumentTypeError(f"cannot read {text} ({e.strerror or e})") from None
    except YamlError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def meshcat_host_arg(text: str) -> str:
    """argparse type of --meshcat-host: localhost, this machine's name, or an IP address of
    this machine (0.0.0.0 / :: for every interface). Checked by binding a socket there, so
    an address that is not this machine's is refused at once (no name lookup is sent)."""
    host = text.strip()
    if host in (LOCAL_HOST, socket.gethostname()):
        return host
    try:
        addr = ipaddress.ip_address(host)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not localhost, this machine's name ({socket.gethostname()}) or an "
            "IP address") from None
    family = socket.AF_INET6 if addr.version == 6 else socket.AF_INET
    try:
        with socket.socket(family, socket.SOCK_STREAM) as s:
            s.bind((str(addr), 0))
    except OSError as e:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not an address of this machine ({e.strerror or e})") from None
    return str(addr)


def add_output(p: argparse.ArgumentParser, default: str | None,
               default_help: str | None = None) -> None:
    """--out (probed for writing) and --quiet (alias --no-progress). default_help: what the
    help says the default is when it is not a fixed folder (default: `default`)."""
    p.add_argument("--out", default=default, type=out_dir_arg,
                   help=f"output folder (default: {default_help or default or 'see above'})")
    p.add_argument("--quiet", "--no-progress", action="store_true",
                   help="no progress bars")


def add_overrides(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key, e.g. --set controller.name=rives "
                        "(repeatable); a mapping merges into the section: "
                        "--set 'camera={fx: 900}' is --set camera.fx=900")


def add_meshcat(p: argparse.ArgumentParser, starts_meshcat: bool) -> None:
    if starts_meshcat:
        p.add_argument("--no-meshcat", action="store_true", help="do not start Meshcat")
        p.add_argument("--meshcat-host", default=LOCAL_HOST, metavar="HOST",
                       type=meshcat_host_arg,
                       help="interface the live Meshcat view listens on (default: localhost, "
                            "this machine only; 0.0.0.0 exposes it to the network)")
    else:
        p.add_argument("--no-meshcat", action="store_true",
                       help="accepted for symmetry; this command does not start Meshcat")


def add_batch(p: argparse.ArgumentParser, workers: int | None = None,
              default_help: str | None = None) -> None:
    """--workers, --backend, --address: how a batch of independent seeded jobs runs
    (experiments.parallel). Without --workers: this machine's cores (local), or every CPU
    of the Ray cluster (ray)."""
    shown = default_help or (workers if workers is not None else
                             f"{max(1, os.cpu_count() or 1)} here; ray: the cluster's CPUs")
    p.add_argument("--workers", type=workers_arg, default=workers,
                   help=f"worker processes, 1 = in this process (default {shown}; at most "
                        f"{MAX_WORKERS}, and a local pool uses at most this machine's CPUs)")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local process pool (default) or Ray (a local one on 127.0.0.1 with "
                        "token authentication, or the cluster of --address / $RAY_ADDRESS)")
    p.add_argument("--address",
                   help="Ray cluster to join, e.g. HEAD_IP:6379, or 'local' for a private "
                        "Ray on 127.0.0.1 (default: $RAY_ADDRESS, else the head `ray start` "
                        "runs on this machine, else a private one)")


# ----------------------------------------------------------------------------- stop status
_STOP_RECORD: dict = {}


def record_stop_in(path: Path | str, command: str, **info) -> None:
    """Name the JSON file where run.py writes how this command ended if SIGINT or SIGTERM
    stops it before it wrote its own ({"status": "interrupted" | "terminated", ...}); the
    files the command finished before the signal are kept."""
    _STOP_RECORD.clear()
    _STOP_RECORD.update(path=Path(path), command=command, info=info,
                        started=time.strftime("%Y-%m-%dT%H:%M:%S"))


def write_stop_record(status: str) -> Path | None:
    """Write the file named by `record_stop_in` (if any) with `status`; its path."""
    if not _STOP_RECORD:
        return None
    from common.io import atomic_write_json

    path = _STOP_RECORD["path"]
    atomic_write_json(path, {"command": _STOP_RECORD["command"], "status": status,
                             "started": _STOP_RECORD["started"],
                             "stopped": time.strftime("%Y-%m-%dT%H:%M:%S"),
                             **_STOP_RECORD["info"]})
    return path
