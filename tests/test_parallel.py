"""The executor (experiments.parallel): the same results for every backend and worker count,
a raising job or a dying worker recorded while the run goes on, and a local Ray that listens
on loopback only with token authentication. Ray is real (one local Ray per test run)."""

from __future__ import annotations

import ipaddress
import json
import os
from pathlib import Path

import pytest

from experiments import parallel
from experiments.parallel import ProbeJob, probe

RAY = pytest.mark.xdist_group("ray")
JOBS = [ProbeJob(i, seed=11, n=500) for i in range(7)]


def results(outcomes) -> dict[int, dict]:
    """{job id: result without the pid}, checking every job came back once."""
    out = {}
    for o in outcomes:
        assert o.ok, o.traceback
        out[o.job.id] = {k: v for k, v in o.result.items() if k not in ("pid", "finished")}
    assert sorted(out) == [j.id for j in JOBS]
    return out


def test_seeds_come_from_the_job_id():
    assert parallel.job_seed(11, 3) == parallel.job_seed(11, 3)
    assert len({parallel.job_seed(11, i) for i in range(100)}) == 100
    assert parallel.job_seed(11, 3) != parallel.job_seed(12, 3)


def test_local_results_do_not_depend_on_the_worker_count():
    one = list(parallel.run(probe, JOBS, workers=1, progress=False))
    two = list(parallel.run(probe, JOBS, workers=2, progress=False))
    assert results(one) == results(two)
    assert {o.result["pid"] for o in one} == {os.getpid()}  # workers=1: in this process
    assert os.getpid() not in {o.result["pid"] for o in two}


@RAY
def test_ray_gives_the_local_results_bit_for_bit(ray_local):
    local = results(parallel.run(probe, JOBS, workers=1, progress=False))
    for workers in (1, 2):
        outs = list(parallel.run(probe, JOBS, backend="ray", workers=workers, progress=False))
        assert results(outs) == local
        assert os.getpid() not in {o.result["pid"] for o in outs}


def _failing_jobs(fail: str) -> list[ProbeJob]:
    return [ProbeJob(i, seed=11, n=500, fail=fail if i == 3 else "") for i in range(7)]


def _check_one_failure(outs, error_part: str, tb_part: str) -> None:
    assert len(outs) == 7
    bad = [o for o in outs if not o.ok]
    assert [o.job.id for o in bad] == [3]
    assert error_part in bad[0].error and tb_part in bad[0].traceback
    good = {o.job.id: o.result["sum"] for o in outs if o.ok}
    ref = {j.id: probe(j)["sum"] for j in JOBS if j.id != 3}
    assert good == ref  # the others ran, unaffected


@pytest.mark.parametrize("workers", [1, 2])
def test_a_raising_job_is_recorded_and_the_run_goes_on(workers):
    outs = list(parallel.run(probe, _failing_jobs("raise"), workers=workers, progress=False))
    _check_one_failure(outs, "ValueError: probe job 3 raised on purpose", "raise ValueError")


def test_a_dying_local_worker_is_recorded_and_the_run_goes_on():
    outs = list(parallel.run(probe, _failing_jobs("die"), workers=2, progress=False))
    _check_one_failure(outs, parallel.WORKER_DIED, "died")


@RAY
def test_on_ray_a_raising_job_and_a_dying_worker_are_recorded(ray_local):
    outs = list(parallel.run(probe, _failing_jobs("raise"), backend="ray", workers=2,
                             progress=False))
    _check_one_failure(outs, "ValueError: probe job 3 raised on purpose", "raise ValueError")
    outs = list(parallel.run(probe, _failing_jobs("die"), backend="ray", workers=2,
                             progress=False))
    _check_one_failure(outs, parallel.WORKER_DIED, "Worker")


def test_results_come_in_job_order_when_jobs_finish_in_reverse():
    # Job 0 busy-works 1.5 s; jobs 1-5 finish at once on the other worker, before it.
    jobs = [ProbeJob(i, seed=11, n=100, seconds=1.5 if i == 0 else 0.0) for i in range(6)]
    outs = list(parallel.run(probe, jobs, workers=2, progress=False))
    assert [o.index for o in outs] == list(range(6))
    assert [o.job.id for o in outs] == list(range(6))
    finished = [o.result["finished"] for o in outs]
    assert all(t < finished[0] for t in finished[1:])  # they did finish first


def test_jobs_are_drawn_lazily_within_a_bounded_window():
    drawn = []

    def jobs():
        for i in range(40):
            drawn.append(i)
            yield ProbeJob(i, seed=11, n=100, seconds=1.0 if i == 0 else 0.0)

    gen = parallel.run(probe, jobs(), workers=2, progress=False, total=40)
    first = next(gen)
    assert first.index == 0
    assert len(drawn) <= 4 * 2 + 1  # the window: 4 jobs per worker past the first not yielded
    rest = list(gen)
    assert [o.index for o in rest] == list(range(1, 40)) and len(drawn) == 40


def test_the_local_pool_is_kept_between_runs_and_ended_when_left_busy():
    def pids(jobs):
        return {o.result["pid"] for o in parallel.run(probe, jobs, workers=2, progress=False)}

    first = pids(JOBS)
    pool = parallel._SHARED["pool"]
    # its worker processes (the stdlib keeps no public handle): a run's jobs may all land on
    # one of them, so each run's pids are compared with the pool's, not with the other run's
    workers = set(pool._processes)
    assert first <= workers and len(workers) == 2
    again = pids(JOBS)
    assert parallel._SHARED["pool"] is pool and again <= workers  # started once, kept warm
    gen = parallel.run(probe, [ProbeJob(i, seconds=0.3) for i in range(6)], workers=2,
                       progress=False)
    next(gen)
    gen.close()  # the caller stops with jobs in flight: that pool is ended
    assert not (pids(JOBS) & workers)  # so the next run starts new workers


def test_the_local_pool_starts_at_most_the_cpus():
    limit = parallel.local_worker_limit()
    assert limit == max(2, len(os.sched_getaffinity(0)))
    jobs = [ProbeJob(i, seed=11, n=100, seconds=0.05) for i in range(3 * limit)]
    outs = list(parallel.run(probe, jobs, workers=limit + 50, progress=False))
    assert 1 <= len({o.result["pid"] for o in outs}) <= limit


_DRIVER = """
import sys
sys.path.insert(0, {root!r})
from experiments import parallel
from experiments.parallel import ProbeJob, probe
jobs = [ProbeJob(i, seconds=120.0) for i in range(4)]
print("started", flush=True)
for out in parallel.run(probe, jobs, workers=2, progress=False):
    print(out.index, flush=True)
"""


def test_workers_die_with_a_killed_driver(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    code = _DRIVER.format(root=str(parallel.PROJECT_ROOT))
    driver = subprocess.Popen([sys.executable, "-c", code],
                              stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert driver.stdout.readline().strip() == "started"
        t_end = time.monotonic() + 120
        workers: set[int] = set()
        while len(workers) < 2:  # the pool's workers, busy with a job (forkserver children)
            assert time.monotonic() < t_end, "the pool did not start"
            workers = {p for p in _descendants(driver.pid) if _busy(p)}
            time.sleep(0.2)
        tree = _descendants(driver.pid)
        assert tree >= workers
        driver.kill()  # SIGKILL: no finally, no atexit in the driver
        driver.wait()
        t_end = time.monotonic() + 60
        while alive := {p for p in tree if _alive(p)}:
            assert time.monotonic() < t_end, f"still running after the driver died: {alive}"
            time.sleep(0.2)
    finally:
        try:
            os.killpg(driver.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _stat(pid: int) -> list[str] | None:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None


def _alive(pid: int) -> bool:
    st = _stat(pid)
    return st is not None and st[0] not in ("Z", "X")


def _busy(pid: int) -> bool:
    """A process that has used more than 0.5 s of CPU (a worker in its job)."""
    st = _stat(pid)
    return st is not None and (int(st[11]) + int(st[12])) / os.sysconf("SC_CLK_TCK") > 0.5


def test_bad_backend_input_is_named():
    with pytest.raises(parallel.ParallelError, match="backend 'spark'"):
        list(parallel.run(probe, JOBS, backend="spark"))
    with pytest.raises(parallel.ParallelError, match="needs --backend ray"):
        list(parallel.run(probe, JOBS, backend="local", address="10.0.0.1:6379"))
    with pytest.raises(parallel.ParallelError, match="workers must be >= 1"):
        list(parallel.run(probe, JOBS, workers=0))


# ----------------------------------------------------------------------------- Ray's sockets
def _descendants(root: int) -> set[int]:
    parent = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            parent[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    out, frontier = set(), {root}
    while frontier:
        frontier = {p for p, pp in parent.items() if pp in frontier} - out
        out |= frontier
    return out


def _socket_inodes(pids: set[int]) -> set[str]:
    inodes = set()
    for pid in pids:
        try:
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                target = os.readlink(fd)
                if target.startswith("socket:["):
                    inodes.add(target[8:-1])
        except OSError:
            continue
    return inodes


def _listening() -> list[tuple[ipaddress.IPv4Address | ipaddress.IPv6Address, int, str]]:
    """(address, port, inode) of every listening TCP socket, from /proc/net/tcp{,6}."""
    out = []
    for name, width in (("tcp", 4), ("tcp6", 16)):
        for line in Path(f"/proc/net/{name}").read_text().splitlines()[1:]:
            f = line.split()
            if f[3] != "0A":  # TCP_LISTEN
                continue
            hexaddr, port = f[1].split(":")
            raw = bytes.fromhex(hexaddr)
            # /proc prints each 32-bit word in host (little-endian) order
            raw = b"".join(raw[i:i + 4][::-1] for i in range(0, width, 4))
            out.append((ipaddress.ip_address(raw), int(port, 16), f[9]))
    return out


def _is_loopback(a) -> bool:
    if isinstance(a, ipaddress.IPv6Address) and a.ipv4_mapped is not None:
        a = a.ipv4_mapped
    return a.is_loopback


@RAY
def test_the_local_ray_listens_on_loopback_only_with_token_auth(ray_local):
    list(parallel.run(probe, JOBS[:2], backend="ray", workers=2, progress=False))  # workers up
    inodes = _socket_inodes(_descendants(os.getpid()) | {os.getpid()})
    mine = [(a, port) for a, port, inode in _listening() if inode in inodes]
    assert len(mine) >= 3  # GCS, raylet, object manager, workers, ...
    assert all(_is_loopback(a) for a, _ in mine), mine
    gcs = ray_local.get_runtime_context().gcs_address
    assert gcs.startswith(parallel.LOOPBACK + ":")
    assert int(gcs.rsplit(":", 1)[1]) in {port for _, port in mine}
    assert parallel.token_auth_enabled()


@RAY
def test_ray_servers_run_with_token_authentication(ray_local):
    """GCS and raylet were started in token mode, with a token (read from their environ)."""
    servers = {}
    for pid in _descendants(os.getpid()):
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0]
            env = dict(kv.split(b"=", 1) for kv in Path(f"/proc/{pid}/environ").read_bytes()
                       .split(b"\0") if b"=" in kv)
        except OSError:
            continue
        name = Path(cmd.decode()).name
        if name in ("gcs_server", "raylet"):
            servers[name] = env
    assert set(servers) == {"gcs_server", "raylet"}
    for env in servers.values():
        assert env.get(b"RAY_AUTH_MODE") == b"token"
        assert env.get(b"RAY_AUTH_TOKEN") or env.get(b"RAY_AUTH_TOKEN_PATH")


# ----------------------------------------------------------------------------- a `ray start` head
def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind((parallel.LOOPBACK, 0))
        return s.getsockname()[1]


def _pids_with(text: str) -> set[int]:
    """Processes whose command line contains `text`, and their children."""
    found, parent = set(), {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            parent[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError):
            continue
        if text in cmd:
            found.add(int(d.name))
    return found | {p for p, pp in parent.items() if pp in found}


@pytest.fixture
def token_head(tmp_path):
    """`ray start --head` with token authentication, on loopback only (Ray's single-machine
    mode, RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0), in a private RAY_TMPDIR; stopped by pid."""
    import secrets
    import shutil
    import signal
    import subprocess
    import sys
    import tempfile
    import time

    tmp = Path(tempfile.mkdtemp(prefix="rh", dir="/tmp"))  # short: Ray's socket paths
    token = tmp / "token"
    token.write_text(secrets.token_hex(16))
    token.chmod(0o600)
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}  # not the
    # session Ray's token (ray_local puts RAY_AUTH_TOKEN in this process's environment)
    env.update(RAY_TMPDIR=str(tmp), RAY_AUTH_MODE="token", RAY_AUTH_TOKEN_PATH=str(token),
               RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0")
    ray_exe = Path(sys.executable).with_name("ray")
    subprocess.run([str(ray_exe), "start", "--head", "--node-ip-address", parallel.LOOPBACK,
                    "--port", str(port), "--num-cpus", "1", "--include-dashboard", "false",
                    "--disable-usage-stats"], env=env, check=True, capture_output=True,
                   timeout=120)
    try:
        yield {"tmp": tmp, "token": token, "port": port, "address": f"127.0.0.1:{port}"}
    finally:
        pids = _pids_with(str(tmp))
        for sig in (signal.SIGTERM, signal.SIGKILL):
            for p in pids:
                try:
                    os.kill(p, sig)
                except ProcessLookupError:
                    pass
            time.sleep(2)
        shutil.rmtree(tmp, ignore_errors=True)


def _driver(tmp_path, head: dict, name: str, with_token: bool, *extra: str):
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env.update(RAY_TMPDIR=str(head["tmp"]), HOME=str(tmp_path), MPLBACKEND="Agg")  # no ~/.ray
    if with_token:
        env["RAY_AUTH_TOKEN_PATH"] = str(head["token"])  # the documented file, no RAY_AUTH_MODE
    out = tmp_path / name
    r = subprocess.run([sys.executable, "run.py", "montecarlo", "--kinematic", "--trials", "2",
                        "--backend", "ray", "--workers", "1", "--quiet", "--out", str(out),
                        *extra], cwd=parallel.PROJECT_ROOT, env=env, capture_output=True,
                       text=True, timeout=600)
    return r, out


@RAY
def test_a_token_head_is_joined_with_its_token_and_refuses_a_driver_without(tmp_path,
                                                                            token_head):
    # The head listens on loopback only (its processes are found by the private temp dir).
    inodes = _socket_inodes(_pids_with(str(token_head["tmp"])))
    mine = [(a, port) for a, port, inode in _listening() if inode in inodes]
    assert token_head["port"] in {port for _, port in mine}
    assert all(_is_loopback(a) for a, _ in mine), mine
    # No --address: the driver finds the running head and joins it with the token file.
    r, out = _driver(tmp_path, token_head, "joined", True)
    assert r.returncode == 0, r.stderr[-3000:]
    assert f"joining the head that runs on this machine at {token_head['address']}" in r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["meta"]["backend"] == "ray" and summary["controllers"]["ibvs"]["trials"] == 2
    # Without the token: refused, with a named error and what to set (exit 2, no traceback).
    r, out = _driver(tmp_path, token_head, "refused", False, "--address",
                     token_head["address"])
    assert r.returncode == 2, r.stderr[-3000:]
    assert "Traceback" not in r.stderr
    assert f"--address '{token_head['address']}': cannot join the Ray cluster" in r.stderr
    assert "refuses a driver without its token" in r.stderr
