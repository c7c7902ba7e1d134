"""Where the many independent jobs of `hmc demos` and `hmc eval` run: this machine's
processes, or a Ray cluster.

A job is one call `fn(args)` of a module-level function on a tuple of plain arguments (an
episode, a trial); it returns a picklable result. `run_jobs` runs a list of them and
returns their results in the list's order, whichever backend ran them, so the tables and
files made from them are the same for the same seeds:

* ``local`` (the default, no extra dependency): `workers` processes on this machine
  (`concurrent.futures.ProcessPoolExecutor`, spawned), or this process itself for one
  worker;
* ``ray``: one Ray task per job, each asking for one CPU, submitted to the cluster at
  `address` (as `ray.init` takes it: ``auto`` for the cluster this machine belongs to,
  ``ray://HOST:10001`` for a remote head node) or, without an address, to a Ray instance
  started on this machine with `workers` CPUs. Every node needs hmc_app installed (the same
  version), and files the jobs write (recordings) go where their arguments say, so give
  them a folder every node can write (shared storage).

In both, a job's BLAS and OpenMP pools are held to one thread: one job, one core.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

from hmc_app.errors import ConfigError

__all__ = ["BACKENDS", "BackendName", "Backend", "run_jobs"]

BackendName = Literal["local", "ray"]
#: The backends `run_jobs` knows.
BACKENDS: tuple[BackendName, ...] = ("local", "ray")
#: Thread pools held to one thread in every job.
_ONE_THREAD = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
#: Environment a job inherits from the caller on any backend (the OpenGL back-end choice).
_PASSED_ON = ("MUJOCO_GL", "PYOPENGL_PLATFORM")

R = TypeVar("R")


@dataclass(frozen=True)
class Backend:
    """name: "local" or "ray"; workers: processes (local) or the CPUs of a Ray instance
    started here (ray without an address); address: the Ray cluster to submit to (ray only;
    None starts a local instance)."""

    name: BackendName = "local"
    workers: int = 1
    address: str | None = None

    def __post_init__(self) -> None:
        if self.name not in BACKENDS:
            raise ConfigError(f"unknown backend {self.name!r}; valid: {', '.join(BACKENDS)}")
        if not (isinstance(self.workers, int) and self.workers >= 1):
            raise ConfigError(f"--workers must be at least 1, got {self.workers}")
        if self.address is not None and self.name != "ray":
            raise ConfigError("--address names a Ray cluster: it needs --backend ray")
        if self.address is not None and not self.address.strip():
            raise ConfigError("--address must not be empty")


def run_jobs(
    fn: Callable[[Any], R],
    jobs: Sequence[Any],
    backend: Backend = Backend(),
    *,
    on_result: Callable[[R], object] | None = None,
) -> list[R]:
    """`[fn(job) for job in jobs]`, run on `backend`; `on_result` is called with each result
    as it arrives (in completion order), for progress bars."""
    if not jobs:
        return []
    if backend.name == "ray":
        return _run_ray(fn, jobs, backend, on_result)
    if backend.workers == 1 or len(jobs) == 1:
        results = []
        for job in jobs:
            results.append(fn(job))
            if on_result is not None:
                on_result(results[-1])
        return results
    return _run_local_pool(fn, jobs, backend.workers, on_result)


def _run_local_pool(fn, jobs, workers: int, on_result) -> list:
    saved = {k: os.environ.get(k) for k in _ONE_THREAD}
    for k in _ONE_THREAD:  # read by the workers as they start: one core per worker
        os.environ[k] = "1"
    out: list[Any] = [None] * len(jobs)
    try:
        # Spawned, not forked: a fork of a process that runs threads (a Ray client's, the
        # software renderer's, a recorder's) can inherit a held lock and hang.
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=context) as pool:
            futures = {pool.submit(fn, job): i for i, job in enumerate(jobs)}
            for fut in as_completed(futures):
                out[futures[fut]] = fut.result()
                if on_result is not None:
                    on_result(out[futures[fut]])
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return out


def _run_ray(fn, jobs, backend: Backend, on_result) -> list:
    try:
        import ray
    except ModuleNotFoundError:
        raise ConfigError("--backend ray needs Ray: pip install 'ray>=2.40' (or hmc_app[ray])") from None
    env = {k: "1" for k in _ONE_THREAD}
    env.update({k: os.environ[k] for k in _PASSED_ON if k in os.environ})
    started = False
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {"runtime_env": {"env_vars": env}, "log_to_driver": False}
        if backend.address is None:
            kwargs.update(num_cpus=backend.workers, include_dashboard=False)
        else:
            kwargs["address"] = backend.address
        try:
            ray.init(**kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            where = backend.address or "a local instance"
            raise ConfigError(f"could not start Ray on {where}: {str(exc).splitlines()[0]}") from None
        started = True
    try:
        task = ray.remote(num_cpus=1)(fn)
        pending = {task.remote(job): i for i, job in enumerate(jobs)}
        out: list[Any] = [None] * len(jobs)
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                out[pending.pop(ref)] = result = ray.get(ref)
                if on_result is not None:
                    on_result(result)
        return out
    finally:
        if started:
            ray.shutdown()
