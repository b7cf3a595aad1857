"""The flags every `run.py` command shares, so each spells and means them the same way.

    --out DIR            output folder
    --quiet              no progress bars (alias --no-progress)
    --no-meshcat         do not start Meshcat (accepted by every command; a command that
                         never starts Meshcat says so in its help)
    --meshcat-host HOST  the interface the live view listens on (default: this machine only)
    --set KEY=VALUE      override a scenario key (repeatable)
    --workers N          worker processes of a batch job
    --backend local|ray  where a batch job runs;  --address ADDR  a Ray cluster to join
"""

from __future__ import annotations

import argparse
import os

LOCAL_HOST = "localhost"


def add_output(p: argparse.ArgumentParser, default: str | None) -> None:
    p.add_argument("--out", default=default,
                   help=f"output folder (default: {default or 'see above'})")
    p.add_argument("--quiet", "--no-progress", dest="quiet", action="store_true",
                   help="no progress bars")


def add_overrides(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key, e.g. --set controller.name=rives "
                        "(repeatable)")


def add_meshcat(p: argparse.ArgumentParser, starts_meshcat: bool) -> None:
    if starts_meshcat:
        p.add_argument("--no-meshcat", action="store_true", help="do not start Meshcat")
        p.add_argument("--meshcat-host", default=LOCAL_HOST, metavar="HOST",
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
    p.add_argument("--workers", type=int, default=workers,
                   help=f"worker processes, 1 = in this process (default {shown})")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local process pool (default) or Ray (a local one on 127.0.0.1 with "
                        "token authentication, or the cluster of --address / $RAY_ADDRESS)")
    p.add_argument("--address", default=None,
                   help="Ray cluster to join, e.g. HEAD_IP:6379 (default: $RAY_ADDRESS, else "
                        "a local Ray)")
