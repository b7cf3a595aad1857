"""One executor for every batch job: a local process pool, this process, or a Ray cluster.

    for out in run(fn, jobs, backend="local", workers=2, desc="montecarlo ibvs"):
        out.index, out.job, out.result, out.error, out.traceback

`run` takes a list of picklable jobs (each carries its own seed, derived from its id: see
`job_seed`, so the results do not depend on the backend or the worker count) and a
module-level function `fn(job)`, and yields an `Outcome` per job *as it finishes*, with a
tqdm bar that names what runs. A job that raises, or whose worker process dies, gives an
Outcome with `error` and `traceback`; the other jobs go on.

Backends
- `local` (default): `workers` processes (a `forkserver` pool: a clean, Drake-safe
  interpreter per worker, started faster than `spawn`), or this process when workers == 1.
  One BLAS/OpenMP/torch thread per worker.
- `ray`: joins the cluster at `address` (or $RAY_ADDRESS); without one it starts a local
  Ray for this process (num_cpus = workers) that listens on 127.0.0.1 only, with token
  authentication on (a fresh random token in this process's environment; nothing is written
  to ~/.ray). The project's code is shipped with a `runtime_env` working_dir, so cluster
  workers need no install (only the same Python packages). The Ray started here is shut
  down at exit; a Ray that was already initialized (e.g. by the tests) is reused. Worker
  output is not echoed to the driver (errors come back in the Outcome; the workers' logs
  are in Ray's session folder, /tmp/ray/session_latest/logs).

Per-process caches (PumaKinematics, loaded checkpoints) are module globals of the job's
module: every worker process (pool or Ray) builds its own once and keeps it.
"""

from __future__ import annotations

import atexit
import multiprocessing as mp
import os
import secrets
import time
import traceback
import zlib
from collections import deque
from collections.abc import Callable, Iterator, Sequence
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


def _worker_init() -> None:
    """In each pool worker (its one math thread comes from the env set by `_pool`)."""
    import threading

    from tqdm import tqdm

    tqdm.set_lock(threading.RLock())  # no multiprocessing semaphore to leak on terminate


# ----------------------------------------------------------------------------- the driver side
def run(fn: Callable, jobs: Sequence, *, workers: int | None = None, backend: str | None = None,
        address: str | None = None, desc: str = "jobs", unit: str = "job",
        progress: bool = True) -> Iterator[Outcome]:
    """Run fn(job) for every job; yield an Outcome per job as it finishes (any order).

    workers: processes (local; default this machine's cores) or tasks in flight (ray; default
    the cluster's CPUs). backend/address default to `DEFAULTS` (see `use_backend`).
    """
    from tqdm import tqdm

    backend = DEFAULTS.backend if backend is None else backend
    address = (DEFAULTS.address if address is None else address) if backend == "ray" else address
    check_backend(backend, address)
    if workers is not None and workers < 1:
        raise ParallelError(f"workers must be >= 1, got {workers}")
    jobs = list(jobs)
    if not jobs:  # nothing to run (e.g. a resumed run that was complete): start nothing
        return
    if backend == "local":
        workers = workers or max(1, os.cpu_count() or 1)
        where = "in this process" if workers == 1 or len(jobs) <= 1 else f"{workers} processes"
        gen = _run_local(fn, jobs, workers)
    else:
        ray = ensure_ray(address, workers)
        cpus = int(ray.cluster_resources().get("CPU", 1))
        workers = workers or cpus
        where = f"ray, {min(workers, cpus)} of {cpus} CPUs"
        gen = _run_ray(ray, fn, jobs, workers, cpus)
    bar = tqdm(total=len(jobs), desc=f"{desc} [{where}]", unit=unit, disable=not progress,
               smoothing=0.05, leave=False)
    failed = 0
    try:
        for out in gen:
            failed += not out.ok
            if failed:
                bar.set_postfix(failed=failed, refresh=False)
            bar.update()
            yield out
    finally:
        gen.close()
        bar.close()


def run_ordered(fn: Callable, jobs: Sequence, **kwargs) -> list[Outcome]:
    """`run`, collected back into job order."""
    outs: list[Outcome | None] = [None] * len(jobs)
    for out in run(fn, jobs, **kwargs):
        outs[out.index] = out
    return outs  # type: ignore[return-value]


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


def _run_local(fn: Callable, jobs: list, workers: int) -> Iterator[Outcome]:
    if workers == 1 or len(jobs) <= 1:
        for i, job in enumerate(jobs):
            yield _outcome(i, job, _call(fn, job))
        return
    pending = deque(range(len(jobs)))
    suspects: deque[int] = deque()  # in flight when a worker died: re-run one at a time
    while pending or suspects:
        alone = bool(suspects)
        queue = suspects if alone else pending
        pool = _pool(1 if alone else workers)
        inflight: dict = {}
        try:
            while queue or inflight:
                while queue and len(inflight) < (1 if alone else workers):
                    i = queue.popleft()
                    inflight[pool.submit(_call, fn, jobs[i])] = i
                done, _ = wait(inflight, return_when=FIRST_COMPLETED)
                broken = []
                for f in done:
                    i = inflight.pop(f)
                    try:
                        yield _outcome(i, jobs[i], f.result())
                    except BrokenProcessPool:
                        broken.append(i)
                if broken:
                    broken += list(inflight.values())
                    if alone:  # it died alone: this job killed it
                        yield _died(broken[0], jobs[broken[0]], "local pool")
                        queue.extendleft(reversed(broken[1:]))
                    else:
                        suspects.extend(sorted(broken))
                    break
        finally:
            _shutdown(pool)


def _pool(workers: int) -> ProcessPoolExecutor:
    """A forkserver pool whose workers use one math thread each."""
    saved = {k: os.environ.get(k) for k in THREAD_VARS}
    os.environ.update({k: "1" for k in THREAD_VARS})
    try:
        pool = ProcessPoolExecutor(workers, mp_context=mp.get_context(START_METHOD),
                                   initializer=_worker_init)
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
    pool.shutdown(wait=False, cancel_futures=True)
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
    """The `ray` module, connected: reuse an initialized Ray, join `address` / $RAY_ADDRESS,
    or start a local one on 127.0.0.1 with token authentication."""
    try:
        import ray
    except ImportError as e:
        raise ParallelError("--backend ray: the ray package is not installed "
                            "(pip install ray==2.60.0)") from e
    if ray.is_initialized():
        return ray
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address:
        try:
            ray.init(address=address, runtime_env=runtime_env(), logging_level="WARNING",
                     log_to_driver=False)
        except Exception as e:  # noqa: BLE001 - ConnectionError, RuntimeError, auth errors
            raise ParallelError(f"--address {address!r}: cannot join the Ray cluster "
                                f"({type(e).__name__}: {e})") from e
    else:
        start_local_ray(num_cpus or max(1, os.cpu_count() or 1))
    return ray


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
    from ray._private.authentication.authentication_token_setup import _enable_token_auth
    from ray._raylet import AuthenticationTokenLoader

    _enable_token_auth()  # RAY_AUTH_MODE=token, and Ray's cached config re-read (as ray.init)
    AuthenticationTokenLoader.instance().reset_cache()  # pick up RAY_AUTH_TOKEN

    # Ray maps a loopback node address to the machine's network address unless "clusters"
    # are off; with them off for this call, GCS, raylet and the object store bind 127.0.0.1.
    saved = ray_constants.ENABLE_RAY_CLUSTER
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        ray.init(num_cpus=num_cpus, include_dashboard=False, _node_ip_address=LOOPBACK,
                 runtime_env=runtime_env(), logging_level="WARNING", log_to_driver=False)
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = saved
    if not token_auth_enabled():
        ray.shutdown()
        raise ParallelError("the local Ray started without token authentication")
    if not _STARTED_RAY:
        atexit.register(stop_ray)
    _STARTED_RAY = True


def token_auth_enabled() -> bool:
    from ray._private.authentication.authentication_utils import is_token_auth_enabled

    return bool(is_token_auth_enabled())


def stop_ray() -> None:
    """Shut down the Ray this process started (a joined cluster keeps running)."""
    import sys

    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        ray.shutdown()


def _run_ray(ray, fn: Callable, jobs: list, workers: int, cpus: int) -> Iterator[Outcome]:
    remote = ray.remote(num_cpus=1, max_retries=0)(_call)
    limit = workers if workers < cpus else 2 * cpus  # a queue of one per CPU hides latency
    fn_ref = ray.put(fn)
    pending = deque(range(len(jobs)))
    inflight: dict = {}
    try:
        while pending or inflight:
            while pending and len(inflight) < limit:
                i = pending.popleft()
                inflight[remote.remote(fn_ref, jobs[i])] = i
            ready, _ = ray.wait(list(inflight), num_returns=1)
            for ref in ready:
                i = inflight.pop(ref)
                try:
                    yield _outcome(i, jobs[i], ray.get(ref))
                except ray.exceptions.RayTaskError as e:  # _call itself failed (unpickling)
                    yield Outcome(i, jobs[i], None, f"{type(e).__name__}: {e}",
                                  getattr(e, "traceback_str", None) or str(e))
                except ray.exceptions.RayError as e:  # the worker died, OOM, node lost
                    yield Outcome(i, jobs[i], None, WORKER_DIED,
                                  f"{type(e).__name__}: {e}")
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
    """Draws from the job's own seed (job_seed(seed, id)); the pid that ran it."""
    import numpy as np

    if job.fail == "raise":
        raise ValueError(f"probe job {job.id} raised on purpose")
    if job.fail == "die":
        os._exit(3)
    t_end = time.perf_counter() + job.seconds
    x = np.random.default_rng(job_seed(job.seed, job.id)).standard_normal(job.n)
    while time.perf_counter() < t_end:
        np.sort(x)
    return {"id": job.id, "sum": float(x.sum()), "first": float(x[0]), "pid": os.getpid()}
