"""A child forked from a driver that has run a local study (os.fork, as mutmut does per
mutant) runs `parallel.run` again: it finishes, with its own forkserver and workers, leaves
the parent's kept pool working, and leaves no process behind on any way out (os._exit,
sys.exit, SIGKILL, or leaving while its workers still start, and staying a zombie a while:
a worker armed only after its forkserver died would find the unreaped driver "alive"); the
named semaphores of a child ended by os._exit are unlinked when it is gone, not at the
parent's exit (the child has its own resource tracker).

Each case runs a real driver script in a subprocess (the fork happens there, not in pytest's
process). A child that has not answered in HANG_S is reported hung and killed by the script:
before the fix, the child waited for ever on the parent's pool (no executor thread in the
child; the forkserver not its own). No timing is asserted: the waits only bound a hang.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from experiments import parallel
from experiments.parent_death import DRIVER_ENV

HANG_S = 90  # the child's answer, a bound on a hang only (the machine is shared)
GONE_S = 60  # a bound on the processes of a dead driver dying

_SCRIPT = r"""
import json, os, select, signal, sys, time
sys.path.insert(0, {root!r})
from experiments import parallel
from experiments.parallel import ProbeJob, probe

def study(n, seconds=0.0):
    outs = list(parallel.run(probe, [ProbeJob(i, seed=3, seconds=seconds) for i in range(n)],
                             workers=2, progress=False))
    assert all(o.ok for o in outs), [o.traceback for o in outs]
    return [o.result["sum"] for o in outs], sorted({{o.result["pid"] for o in outs}})

def pool_pids():
    return sorted(parallel._SHARED["pool"]._processes)

def sem_files():  # the named semaphores of the kept pool's queues (Linux: /dev/shm/sem.*)
    q = parallel._SHARED["pool"]._call_queue
    return ["/dev/shm/sem." + lock._semlock.name.lstrip("/") for lock in (q._rlock, q._wlock)]

def cpu_s(pid):
    st = open(f"/proc/{{pid}}/stat").read().rsplit(")", 1)[1].split()
    return (int(st[11]) + int(st[12])) / os.sysconf("SC_CLK_TCK")

def state(pid):  # "R", "S", "T", "Z", ... or None when gone
    try:
        return open(f"/proc/{{pid}}/stat").read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return None

def answer(fd, deadline):
    buf = b""
    while time.monotonic() < deadline:
        if select.select([fd], [], [], 0.2)[0]:
            chunk = os.read(fd, 65536)
            if not chunk:
                return {{"closed": True}}
            buf += chunk
            if buf.endswith(b"\n"):
                return json.loads(buf)
    return {{"hung": True}}

mode = sys.argv[1]
first, _ = study(4)
parent_pool = pool_pids()
r, w = os.pipe()
pid = os.fork()
if pid == 0:
    os.close(r)
    try:
        if mode in ("early", "killed"):
            parallel._shared_pool(2)
            msg = {{"pool": pool_pids()}}
        if mode == "early":  # leave while the workers still start: stopped before their
            for p in msg["pool"]:  # initializer (they import for a while), the parent
                os.kill(p, signal.SIGSTOP)  # lets them go on once the child is gone
            from multiprocessing import forkserver
            msg["forkserver"] = forkserver._forkserver._forkserver_pid
        else:
            sums, pids = study(4)
            msg = {{"same": sums == first, "pids": pids, "pool": pool_pids(), "sems": sem_files(),
                   "sems_exist": all(os.path.exists(f) for f in sem_files())}}
    except BaseException as e:
        msg = {{"error": repr(e)}}
    os.write(w, (json.dumps(msg) + "\n").encode())
    if mode == "killed":  # busy with long jobs (the kept pool) when the parent SIGKILLs it
        study(2, seconds=300.0)
    if mode == "sys_exit":
        sys.exit(0)  # the interpreter's exit: atexit runs
    os._exit(0)  # no atexit, no finally (mutmut's way out)
os.close(w)
print(json.dumps({{"drivers": [os.getpid(), pid]}}), flush=True)
deadline = time.monotonic() + {hang_s}
child = {{"pid": pid, "answer": answer(r, deadline)}}
if mode == "killed" and "pool" in child["answer"]:
    while time.monotonic() < deadline and not all(cpu_s(p) > 0.5
                                                  for p in child["answer"]["pool"]):
        time.sleep(0.2)  # its workers are in their jobs
    child["busy"] = all(cpu_s(p) > 0.5 for p in child["answer"]["pool"])
if mode == "killed" or child["answer"].get("hung"):
    os.kill(pid, signal.SIGKILL)
if mode == "early" and "pool" in child["answer"]:
    fs = child["answer"]["forkserver"]
    while time.monotonic() < deadline and (state(pid) != "Z" or state(fs) not in (None, "Z")):
        time.sleep(0.05)  # the child has exited (not reaped: a zombie), its forkserver died
    for p in child["answer"]["pool"]:
        os.kill(p, signal.SIGCONT)
    time.sleep(3)  # the workers start while the child is still a zombie (a busy parent)
child["status"] = os.waitpid(pid, 0)[1]
sems = child["answer"].get("sems", [])
while time.monotonic() < deadline + 60 and any(os.path.exists(f) for f in sems):
    time.sleep(0.2)  # its resource tracker unlinks them when the child and its workers are gone
child["sems_left"] = [f for f in sems if os.path.exists(f)]  # while this parent still runs
again, _ = study(4)
print(json.dumps({{"child": child, "parent_same": again == first,
                  "parent_pool_kept": pool_pids() == parent_pool, "parent_pool": parent_pool,
                  "parent": os.getpid()}}), flush=True)
"""


def _pool_processes(driver: int) -> set[int]:
    """Live processes started for the pool of `driver` (its forkserver and workers carry
    DRIVER_ENV=driver in their environment)."""
    mark = f"{DRIVER_ENV}={driver}".encode()
    found = set()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            env = (d / "environ").read_bytes().split(b"\0")
            state = (d / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if mark in env and state not in ("Z", "X"):
            found.add(int(d.name))
    return found


def _wait_gone(driver: int) -> set[int]:
    t_end = time.monotonic() + GONE_S
    while (left := _pool_processes(driver)) and time.monotonic() < t_end:
        time.sleep(0.2)
    return left


@pytest.fixture
def run_script(tmp_path):
    """run_script(mode) -> the script's report. At teardown, after the test's checks,
    whatever a failed case left behind is killed (by pid: the pools of its two drivers)."""
    out_file, err_file = tmp_path / "stdout.txt", tmp_path / "stderr.txt"
    procs = []

    def run(mode: str) -> dict:
        code = _SCRIPT.format(root=str(parallel.PROJECT_ROOT), hang_s=HANG_S)
        with open(out_file, "w") as o, open(err_file, "w") as e:  # files: a process left
            proc = subprocess.Popen([sys.executable, "-c", code, mode],  # behind holds no pipe
                                    cwd=parallel.PROJECT_ROOT, stdout=o, stderr=e,
                                    start_new_session=True)
            procs.append(proc)
            rc = proc.wait(timeout=HANG_S + 240)
        stderr = err_file.read_text()
        assert rc == 0, stderr[-3000:]
        out = json.loads(out_file.read_text().strip().splitlines()[-1])
        assert not out["child"]["answer"].get("hung"), "the forked child hung on the parent's pool"
        assert out["parent_same"] and out["parent_pool_kept"]  # the child left the parent's alone
        assert "Traceback" not in stderr and "Exception ignored" not in stderr, stderr
        # The parent exited normally: its pool ended with it.
        assert not _wait_gone(out["parent"]), "the parent's pool outlived it"
        return out

    yield run
    for proc in procs:
        if proc.poll() is None:
            os.killpg(proc.pid, 9)
    lines = out_file.read_text().splitlines() if out_file.exists() else []
    for driver in json.loads(lines[0])["drivers"] if lines else []:
        for pid in _pool_processes(driver):
            os.kill(pid, 9)


@pytest.mark.parametrize("mode", ["os_exit", "sys_exit"])
def test_a_forked_child_runs_its_own_pool_and_leaves_nothing(mode, run_script):
    out = run_script(mode)
    child = out["child"]
    answer = child["answer"]
    assert "error" not in answer, answer
    assert answer["same"]  # the same results as the parent's run
    assert len(answer["pool"]) == 2
    assert set(answer["pids"]) <= set(answer["pool"])  # the child's own workers ran them
    assert not set(answer["pool"]) & set(out["parent_pool"])
    assert os.waitstatus_to_exitcode(child["status"]) == 0
    # The child's named semaphores were unlinked when it was gone, not at the parent's exit.
    assert len(answer["sems"]) == 2 and answer["sems_exist"]  # the names are the files
    assert child["sems_left"] == [], child
    assert not _wait_gone(child["pid"]), "the child's forkserver or workers outlived it"


def test_a_child_that_leaves_while_its_workers_start_leaves_nothing(run_script):
    out = run_script("early")
    child = out["child"]
    answer = child["answer"]
    assert "error" not in answer and len(answer["pool"]) == 2, answer
    assert not set(answer["pool"]) & set(out["parent_pool"])  # its own, not the parent's
    assert not _wait_gone(child["pid"]), "a starting worker outlived the child"


def test_a_killed_child_takes_its_pool_with_it(run_script):
    child = run_script("killed")["child"]
    assert len(child["answer"]["pool"]) == 2 and child["busy"], child
    assert os.WIFSIGNALED(child["status"]) and os.WTERMSIG(child["status"]) == 9
    assert not _wait_gone(child["pid"]), "the killed child's workers go on"
