"""One executor for every batch job: a local process pool, this process, or a Ray cluster.

    for out in run(fn, jobs, backend="local", workers=2, desc="montecarlo ibvs"):
        out.index, out.job, out.result, out.error, out.traceback

`run` takes picklable jobs (a sequence or any iterable, drawn lazily; each carries its own
seed, derived from its id: see `job_seed`, so the results do not depend on the backend or
the worker count) and a module-level function `fn(job)`, and yields an `Outcome` per job
**in job order**, with a tqdm bar that names what runs. A result back before an earlier one
waits; at most 4 jobs per worker past the first unfinished one are handed out, so what waits
is bounded. A job that raises, or whose worker process dies, gives an Outcome with `error`
and `traceback`; the other jobs go on.

Backends
- `local` (default): `workers` processes (a `forkserver` pool: a clean, Drake-safe
  interpreter per worker, started faster than `spawn`), or this process when workers == 1.
  At most `local_worker_limit()` processes (the CPUs, at least 2) and never more than the
  jobs. One BLAS/OpenMP/torch thread per worker. The pool is kept between runs of the same
  size (its workers stay warm, with their caches) and ended when a run leaves it busy or
  broken, and at exit. Its forkserver and workers die with the driver, even a SIGKILLed one
  (`experiments.parent_death`); they ignore SIGINT (the driver decides and ends them). A
  child forked from the driver (os.fork; mutmut forks one per mutant) leaves the parent's
  pool alone and starts its own on its first `run` (`_after_fork`).
- `ray`: joins the cluster at `address` (or $RAY_ADDRESS, or the head `ray start` runs on
  this machine, said on stderr); with none, or address "local", it starts a private Ray
  for this process (num_cpus = workers) that listens on 127.0.0.1 only, with token
  authentication on (a fresh random token in this process's environment; nothing is written
  to ~/.ray). Joining with a token at hand sets RAY_AUTH_MODE=token for this driver, which
  Ray 2.60 needs to send it. The project's code is shipped with a `runtime_env` working_dir,
  so cluster workers need no install (only the same Python packages). The Ray started here
  is shut down at exit; a Ray that was already initialized (e.g. by the tests) is reused.
  Worker output is not echoed to the driver, and Ray's log lines below ERROR are not
  printed (errors come back in the Outcome; the workers' logs are in Ray's session folder,
  /tmp/ray/session_latest/logs).

Per-process caches (PumaKinematics, loaded checkpoints) are module globals of the job's
module: every worker process (pool or Ray) builds its own once and keeps it.
"""

from __future__ import annotations

import atexit
import multiprocessing as mp
import os
import secrets
import sys
import time
import traceback
import zlib
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

from common.paths import PROJECT_ROOT

BACKENDS = ("local", "ray")
START_METHOD = "forkserver"  # measured against spawn in benchmarks/parallel.py
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
LOOPBACK = "127.0.0.1"
# What the Ray runtime_env leaves out of the shipped project (the checkpoints under
# controllers/ann/ are kept: the ann controller needs them).
RAY_EXCLUDES = [".git", ".venv", "out", "docs", "**/__pycache__", ".pytest_cache",
                ".ruff_cache", ".hypothesis", "*.egg-info", "build", "*.npz", "*.png",
                "*.html"]
WORKER_DIED = "WorkerDied"


class ParallelError(ValueError):
    """Bad executor input (backend, workers, address): the message names it."""


@dataclass(frozen=True)
class Outcome:
    """One finished job: its position in the job list, the job, and a result or an error."""

    index: int
    job: Any
    result: Any = None
    error: str | None = None  # "ExceptionType: message"; WORKER_DIED when the process died
    traceback: str | None = None
    wall_time_s: float = 0.0  # inside the worker (0 when the worker died)

    @property
    def ok(self) -> bool:
        return self.error is None


@dataclass
class Defaults:
    """The backend `run` uses when a caller does not say (set by a command's flags)."""

    backend: str = "local"
    address: str | None = None


DEFAULTS = Defaults()


def use_backend(backend: str, address: str | None = None) -> None:
    """Make `backend` (and its Ray address) the default of every later `run` call."""
    check_backend(backend, address)
    DEFAULTS.backend, DEFAULTS.address = backend, address


def check_backend(backend: str, address: str | None) -> None:
    if backend not in BACKENDS:
        raise ParallelError(f"backend {backend!r}: expected one of {BACKENDS}")
    if address is not None and backend != "ray":
        raise ParallelError(f"--address {address!r} is a Ray cluster address; "
                            "it needs --backend ray")


def job_seed(base_seed: int, job_id: object) -> int:
    """A 63-bit seed from (base seed, job id): the same for any backend or worker count."""
    import numpy as np

    key = zlib.crc32(repr(job_id).encode())
    return int(np.random.SeedSequence([int(base_seed), key]).generate_state(2, np.uint64)[0]
               >> np.uint64(1))


# ----------------------------------------------------------------------------- the worker side
def _call(fn: Callable, job: Any) -> tuple[Any, str | None, str | None, float]:
    """fn(job) -> (result, error, traceback, seconds); an Exception becomes the error."""
    t0 = time.perf_counter()
    try:
        return fn(job), None, None, time.perf_counter() - t0
    except Exception as e:  # noqa: BLE001 - recorded in the Outcome, the run goes on
        return None, f"{type(e).__name__}: {e}", traceback.format_exc(), \
            time.perf_counter() - t0


def _worker_init(driver_pid: int) -> None:
    """In each pool worker (its one math thread comes from the env set by `_pool`)."""
    import threading

    from tqdm import tqdm

    from common.signals import ignore_stop_signals
    from experiments.parent_death import arm_worker

    arm_worker(driver_pid)
    ignore_stop_signals()  # Ctrl-C reaches the whole process group: the driver handles it
    tqdm.set_lock(threading.RLock())  # no multiprocessing semaphore to leak on terminate


# ----------------------------------------------------------------------------- the driver side
def local_worker_limit() -> int:
    """The most processes a local pool starts: the CPUs this process may use (at least 2)."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    return max(2, cpus)


class _Source:
    """The jobs, drawn lazily; a job is handed out only within `window` of the first job
    not yet yielded, so the results waiting for their turn stay bounded."""

    def __init__(self, jobs: Iterable, window: int) -> None:
        self._it = enumerate(jobs)
        self._peek: tuple[int, Any] | None = None
        self._done = False
        self.window = window
        self.next_out = 0  # the index `run` yields next

    def exhausted(self) -> bool:
        if self._peek is None and not self._done:
            self._peek = next(self._it, None)
            self._done = self._peek is None
        return self._done

    def take(self, force: bool = False) -> tuple[int, Any] | None:
        """(index, job), or None when there is none or the window is full."""
        if self.exhausted():
            return None
        if not force and self._peek[0] >= self.next_out + self.window:
            return None
        ij, self._peek = self._peek, None
        return ij


def run(fn: Callable, jobs: Iterable, *, workers: int | None = None,
        backend: str | None = None, address: str | None = None, desc: str = "jobs",
        unit: str = "job", progress: bool = True, total: int | None = None
        ) -> Iterator[Outcome]:
    """Run fn(job) for every job; yield an Outcome per job, in job order.

    jobs: a sequence or any iterable (drawn lazily, so a long run need not hold its job
    list; give `total` for the progress bar when it has no len). workers: processes (local;
    default and at most `local_worker_limit()`) or tasks in flight (ray; default the
    cluster's CPUs). backend/address default to `DEFAULTS` (see `use_backend`). A job whose
    result is back before an earlier one's waits (at most a few per worker).
    """
    from tqdm import tqdm

    backend = DEFAULTS.backend if backend is None else backend
    address = (DEFAULTS.address if address is None else address) if backend == "ray" else address
    check_backend(backend, address)
    if workers is not None and workers < 1:
        raise ParallelError(f"workers must be >= 1, got {workers}")
    if total is None and hasattr(jobs, "__len__"):
        total = len(jobs)
    if backend == "local":
        workers = min(workers or local_worker_limit(), local_worker_limit(),
                      total if total else local_worker_limit())
        src = _Source(jobs, window=4 * workers)
        if src.exhausted():  # nothing to run (e.g. a resumed run that was complete)
            return
        where = "in this process" if workers == 1 else f"{workers} processes"
        gen = _run_local(fn, src, workers)
    else:
        src = _Source(jobs, window=1)
        if src.exhausted():
            return
        where, gen = _start_ray(fn, src, address, workers)
    bar = tqdm(total=total, desc=f"{desc} [{where}]", unit=unit, disable=not progress,
               smoothing=0.05, leave=False)
    failed = 0
    waiting: dict[int, Outcome] = {}
    try:
        for out in gen:
            failed += not out.ok
            if failed:
                bar.set_postfix(failed=failed, refresh=False)
            bar.update()
            waiting[out.index] = out
            while src.next_out in waiting:
                ready = waiting.pop(src.next_out)
                src.next_out += 1
                yield ready
    finally:
        gen.close()
        bar.close()


def _start_ray(fn: Callable, src: _Source, address: str | None, workers: int | None
               ) -> tuple[str, Iterator[Outcome]]:
    """Join (or start) Ray and run fn over src on it: (where, the outcomes as they finish)."""
    ray = ensure_ray(address, workers)
    cpus = int(ray.cluster_resources().get("CPU", 1))
    workers = workers or cpus
    limit = workers if workers < cpus else 2 * cpus  # a queue of one per CPU hides latency
    src.window = 4 * limit
    return f"ray, {min(workers, cpus)} of {cpus} CPUs", _run_ray(ray, fn, src, limit)


def run_ordered(fn: Callable, jobs: Sequence, **kwargs) -> list[Outcome]:
    """`run`, collected in a list (in job order)."""
    return list(run(fn, jobs, **kwargs))


def raise_on_error(outcomes: Sequence[Outcome], what: str) -> list:
    """The results in order, or a RuntimeError naming the first failed job and its traceback."""
    bad = [o for o in outcomes if not o.ok]
    if bad:
        o = bad[0]
        raise RuntimeError(f"{what}: {len(bad)} of {len(outcomes)} jobs failed; the first, job "
                           f"{o.index} ({o.job!r:.200}): {o.error}\n{o.traceback or ''}")
    return [o.result for o in outcomes]


def _outcome(i: int, job: Any, res: tuple) -> Outcome:
    result, error, tb, dt = res
    return Outcome(i, job, result, error, tb, dt)


def _died(i: int, job: Any, how: str) -> Outcome:
    return Outcome(i, job, None, WORKER_DIED, f"the worker process died while running this job "
                   f"({how}); no Python traceback: it was killed or crashed in native code")


def _run_local(fn: Callable, src: _Source, workers: int) -> Iterator[Outcome]:
    """As completed (run() puts them in order)."""
    if workers == 1:
        while (ij := src.take(force=True)) is not None:
            yield _outcome(*ij, _call(fn, ij[1]))
        return
    suspects: deque[tuple[int, Any]] = deque()  # in flight when a worker died: one at a time
    while suspects or not src.exhausted():
        alone = bool(suspects)
        size = 1 if alone else workers
        pool = _pool(1) if alone else _shared_pool(size)
        inflight: dict = {}
        clean = False  # the pool is idle and whole: the shared one is kept for the next run
        try:
            while True:
                while len(inflight) < size:
                    if alone:
                        ij = suspects.popleft() if suspects else None
                    else:
                        ij = src.take(force=not inflight)
                    if ij is None:
                        break
                    inflight[pool.submit(_call, fn, ij[1])] = ij
                if not inflight:
                    clean = not alone
                    break
                done, _ = wait(inflight, return_when=FIRST_COMPLETED)
                broken = []
                for f in done:
                    ij = inflight.pop(f)
                    try:
                        res = f.result()
                    except BrokenProcessPool:
                        broken.append(ij)
                        continue
                    yield _outcome(*ij, res)
                if broken:
                    broken += list(inflight.values())
                    broken.sort(key=lambda x: x[0])
                    if alone:  # it died alone: this job killed it
                        yield _died(*broken[0], "local pool")
                        suspects.extendleft(reversed(broken[1:]))
                    else:
                        suspects.extend(broken)
                    break
        finally:
            if not clean:  # jobs still running (Ctrl-C, the caller stopped) or it broke
                _drop_shared(pool)
                _shutdown(pool)


# The local pool outlives a `run`: its workers stay started, with their imports and
# per-process caches (kinematics, checkpoints), for the next `run` of the same size (as Ray's
# workers do). It is ended when a run leaves it busy or broken, and at exit. It belongs to
# the process that made it: a child forked from that process forgets it (`_after_fork`).
_SHARED: dict[str, Any] = {"pool": None, "size": 0}


def _shared_pool(size: int) -> ProcessPoolExecutor:
    if _SHARED["pool"] is not None and _SHARED["size"] != size:
        _shutdown(_SHARED["pool"])
        _SHARED["pool"] = None
    if _SHARED["pool"] is None:
        if not _SHARED.get("atexit"):
            atexit.register(close_pool)
            _SHARED["atexit"] = True
        _SHARED.update(pool=_pool(size), size=size)
    return _SHARED["pool"]


def _drop_shared(pool: ProcessPoolExecutor) -> None:
    if _SHARED["pool"] is pool:
        _SHARED.update(pool=None, size=0)


def close_pool() -> None:
    """End the kept local pool (at exit; also callable)."""
    pool, _SHARED["pool"], _SHARED["size"] = _SHARED["pool"], None, 0
    if pool is not None:
        _shutdown(pool)


def _after_fork() -> None:
    """In a child forked (os.fork) from a process that has run a pool, e.g. mutmut's child
    per mutant: the kept pool, its executor thread, its forkserver, its workers and the
    resource tracker are the parent's. A job given to the inherited pool waits for ever (the
    executor's thread did not survive the fork), the stdlib's waitpid on the inherited
    forkserver raises ChildProcessError (not this child's child), and at exit
    multiprocessing would join the parent's workers. So the child forgets them all, touching
    none (they go on serving the parent), and its next `run` starts a forkserver, workers
    and resource tracker of its own, which die with it (the tracker then unlinks the
    semaphores a child ended by os._exit or SIGKILL left, not the parent's at its exit)."""
    import threading
    from multiprocessing import forkserver, process, resource_tracker

    _SHARED.update(pool=None, size=0)
    process._children.clear()  # the parent's processes (this set is the child's copy)
    fs = forkserver._forkserver
    rt = resource_tracker._resource_tracker
    for fd in (fs._forkserver_alive_fd, rt._fd):  # the parent's ends: their EOF ends them
        if fd is not None:
            os.close(fd)
    fs._forkserver_alive_fd = fs._forkserver_pid = fs._forkserver_address = None
    rt._fd = rt._pid = None
    fs._lock = threading.Lock()  # in case another thread of the parent held one at the fork
    rt._lock = threading.RLock()


def _pool(workers: int) -> ProcessPoolExecutor:
    """A forkserver pool whose workers use one math thread each."""
    from experiments.parent_death import DRIVER_ENV

    if not _SHARED.get("at_fork"):
        os.register_at_fork(after_in_child=_after_fork)
        _SHARED["at_fork"] = True
    saved = {k: os.environ.get(k) for k in (*THREAD_VARS, DRIVER_ENV)}
    os.environ.update({k: "1" for k in THREAD_VARS})
    os.environ[DRIVER_ENV] = str(os.getpid())  # the forkserver dies with this process
    ctx = mp.get_context(START_METHOD)
    ctx.set_forkserver_preload(["__main__", "experiments.parent_death"])
    try:
        pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_init,
                                   initargs=(os.getpid(),))
        for _ in range(workers):  # start them now, while the env says one thread
            pool.submit(int)
        return pool
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _shutdown(pool: ProcessPoolExecutor) -> None:
    """Stop the pool now: cancel what is queued and end the worker processes."""
    procs = list(getattr(pool, "_processes", {}).values())  # no public handle on them
    pool.shutdown(wait=False)  # the queued jobs die with the workers below; nothing reads them
    for p in procs:
        if p.is_alive():
            p.terminate()
    for p in procs:
        p.join(timeout=5)


# ----------------------------------------------------------------------------- Ray
_STARTED_RAY = False


def runtime_env() -> dict:
    """Ship the project (working_dir, without .git/.venv/out/...) and one math thread."""
    return {"working_dir": str(PROJECT_ROOT), "excludes": RAY_EXCLUDES,
            "env_vars": {k: "1" for k in THREAD_VARS}}


def ensure_ray(address: str | None = None, num_cpus: int | None = None):
    """The `ray` module, connected. Reuse an initialized Ray; else join `address`, else
    $RAY_ADDRESS, else the head `ray start` runs on this machine (said on stderr); else, or
    with address "local", start a private Ray on 127.0.0.1 with token authentication."""
    try:
        import ray
    except ImportError as e:
        raise ParallelError("--backend ray: the ray package is not installed "
                            "(pip install ray==2.60.0)") from e
    if ray.is_initialized():
        return ray
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address is None:
        address = running_head()
        if address is not None:
            print(f"ray: joining the head that runs on this machine at {address} (started "
                  "with `ray start`); --address local starts a private Ray instead",
                  file=sys.stderr)
    if address is None or address == "local":
        start_local_ray(num_cpus or local_worker_limit())
    else:
        join_ray(address)
    return ray


def running_head() -> str | None:
    """The GCS address of a head started with `ray start` on this machine and still running
    (Ray's ray_current_cluster file under $RAY_TMPDIR or /tmp, and a live gcs_server), else
    None."""
    from ray._private import services

    addr = services.find_bootstrap_address(None)
    if not addr:
        return None
    port = addr.rsplit(":", 1)[-1]
    live = {a.rsplit(":", 1)[-1] for a in services.find_gcs_addresses()}
    return addr if port in live else None


def token_available() -> bool:
    """Whether this process has a Ray token: $RAY_AUTH_TOKEN, $RAY_AUTH_TOKEN_PATH or
    ~/.ray/auth_token."""
    path = os.environ.get("RAY_AUTH_TOKEN_PATH")
    return bool(os.environ.get("RAY_AUTH_TOKEN") or (path and os.path.isfile(path))
                or os.path.isfile(os.path.expanduser("~/.ray/auth_token")))


def _is_loopback_address(address: str) -> bool:
    """Whether a Ray address ([scheme://]host:port) is on this machine (common.net)."""
    from common.net import is_loopback_host

    return is_loopback_host(address.split("://")[-1].rsplit(":", 1)[0].strip("[]"))


def join_ray(address: str) -> None:
    """Join the cluster at `address`. With a token at hand and RAY_AUTH_MODE unset, token
    mode is set for this driver (Ray 2.60 sends no token otherwise, and a token head refuses
    the driver with InvalidAuthToken). A loopback address keeps the driver on loopback."""
    import ray
    from ray._private import ray_constants

    if os.environ.get("RAY_AUTH_MODE") is None and token_available():
        _token_mode()
    saved = ray_constants.ENABLE_RAY_CLUSTER
    if _is_loopback_address(address):
        ray_constants.ENABLE_RAY_CLUSTER = False  # else the driver binds the network address
    try:
        ray.init(address=address, runtime_env=runtime_env(), logging_level="ERROR",
                 log_to_driver=False)
    except Exception as e:  # noqa: BLE001 - ConnectionError, RuntimeError, auth errors
        if token_available():
            hint = ("this driver sent the token it has (RAY_AUTH_MODE=token); is it the "
                    "head's, and is the address right?")
        else:
            hint = ("a head with token authentication (RAY_AUTH_MODE=token) refuses a driver "
                    "without its token: set RAY_AUTH_TOKEN, or RAY_AUTH_TOKEN_PATH to a copy "
                    "of the head's token file (docs/scale_out.md)")
        raise ParallelError(f"--address {address!r}: cannot join the Ray cluster "
                            f"({type(e).__name__}: {str(e)[:300]}); {hint}") from None
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = saved


def start_local_ray(num_cpus: int) -> None:
    """A Ray for this process only: every socket on 127.0.0.1, token authentication on."""
    global _STARTED_RAY
    mode = os.environ.get("RAY_AUTH_MODE")
    if mode is not None and mode.lower() != "token":
        raise ParallelError(f"RAY_AUTH_MODE={mode}: the local Ray of this project keeps token "
                            "authentication on; unset RAY_AUTH_MODE (or set it to token)")
    if not (os.environ.get("RAY_AUTH_TOKEN") or os.environ.get("RAY_AUTH_TOKEN_PATH")):
        os.environ["RAY_AUTH_TOKEN"] = secrets.token_hex(16)  # inherited by Ray's processes
    import ray
    from ray._private import ray_constants

    _token_mode()

    # Ray maps a loopback node address to the machine's network address unless "clusters"
    # are off; with them off for this call, GCS, raylet and the object store bind 127.0.0.1.
    saved = ray_constants.ENABLE_RAY_CLUSTER
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        ray.init(address="local", num_cpus=num_cpus, include_dashboard=False,
                 _node_ip_address=LOOPBACK, runtime_env=runtime_env(), logging_level="ERROR",
                 log_to_driver=False)
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = saved
    if not token_auth_enabled():
        ray.shutdown()
        raise ParallelError("the local Ray started without token authentication")
    if not _STARTED_RAY:
        atexit.register(stop_ray)
    _STARTED_RAY = True


def _token_mode() -> None:
    """RAY_AUTH_MODE=token for this process, with Ray's cached config and token re-read."""
    from ray._private.authentication.authentication_token_setup import _enable_token_auth
    from ray._raylet import AuthenticationTokenLoader

    _enable_token_auth()  # RAY_AUTH_MODE=token, and Ray's cached config re-read (as ray.init)
    AuthenticationTokenLoader.instance().reset_cache()  # pick up RAY_AUTH_TOKEN(_PATH)


def token_auth_enabled() -> bool:
    from ray._private.authentication.authentication_utils import is_token_auth_enabled

    return bool(is_token_auth_enabled())


def stop_ray() -> None:
    """Shut down the Ray this process started (a joined cluster keeps running)."""
    import sys

    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        ray.shutdown()


def _run_ray(ray, fn: Callable, src: _Source, limit: int) -> Iterator[Outcome]:
    """As completed (run() puts them in order); at most `limit` tasks in flight."""
    remote = ray.remote(num_cpus=1, max_retries=0)(_call)
    fn_ref = ray.put(fn)
    inflight: dict = {}
    try:
        while True:
            while len(inflight) < limit and (ij := src.take(force=not inflight)) is not None:
                inflight[remote.remote(fn_ref, ij[1])] = ij
            if not inflight:
                break
            ready, _ = ray.wait(list(inflight), num_returns=1)
            for ref in ready:
                i, job = inflight.pop(ref)
                try:
                    yield _outcome(i, job, ray.get(ref))
                except ray.exceptions.RayTaskError as e:  # _call itself failed (unpickling)
                    yield Outcome(i, job, None, f"{type(e).__name__}: {e}",
                                  getattr(e, "traceback_str", None) or str(e))
                except ray.exceptions.RayError as e:  # the worker died, OOM, node lost
                    yield Outcome(i, job, None, WORKER_DIED, f"{type(e).__name__}: {e}")
    finally:
        for ref in inflight:
            ray.cancel(ref, force=True)


# ----------------------------------------------------------------------------- self-test jobs
@dataclass(frozen=True)
class ProbeJob:
    """A seeded job for tests and benchmarks: n random draws, optionally raising or dying."""

    id: int
    seed: int = 0
    n: int = 1000
    seconds: float = 0.0  # busy-work (CPU, not sleep) this long
    fail: str = ""  # "" | "raise" | "die"


def probe(job: ProbeJob) -> dict:
    """Draws from the job's own seed (job_seed(seed, id)); the pid that ran it and when it
    finished (s since the epoch)."""
    import numpy as np

    if job.fail == "raise":
        raise ValueError(f"probe job {job.id} raised on purpose")
    if job.fail == "die":
        os._exit(3)
    t_end = time.perf_counter() + job.seconds
    x = np.random.default_rng(job_seed(job.seed, job.id)).standard_normal(job.n)
    while time.perf_counter() < t_end:
        np.sort(x)
    return {"id": job.id, "sum": float(x.sum()), "first": float(x[0]), "pid": os.getpid(),
            "finished": time.time()}
