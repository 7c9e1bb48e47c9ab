"""Where a study's units run: in this process, in a local process pool, or as Ray tasks.

Every executor takes ``submit(fn, *args)`` and returns a :class:`concurrent.futures.Future`;
``wait_one`` returns one that has finished; ``slots`` is how many may run at once (the driver
submits no more, so finished units reach the disk early). A unit is a pure function of its arguments returning
the bytes of its files (see :mod:`experiments.study.units`), so the driver alone writes the study
directory: Ray workers on other machines need no shared file system.
"""

from __future__ import annotations

import concurrent.futures as futures
import multiprocessing
import os

from mjx_vehicle.errors import UsageError

EXECUTORS = ("local", "ray")


class InlineExecutor:
    """``--workers 1``: each unit runs when it is submitted, in this process."""

    slots = 1

    def submit(self, fn, *args) -> futures.Future:
        job: futures.Future = futures.Future()
        try:
            job.set_result(fn(*args))
        except BaseException as exc:
            job.set_exception(exc)
        return job

    def wait_one(self, jobs: list[futures.Future]) -> futures.Future:
        return jobs[0]

    def shutdown(self) -> None:
        pass


class PoolExecutor:
    """``--workers N``: N spawned processes (no fork once torch has started its threads)."""

    def __init__(self, workers: int):
        self.slots = workers
        self.pool = futures.ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))

    def submit(self, fn, *args) -> futures.Future:
        return self.pool.submit(fn, *args)

    def wait_one(self, jobs: list[futures.Future]) -> futures.Future:
        done, _ = futures.wait(jobs, return_when=futures.FIRST_COMPLETED)
        return min(done, key=jobs.index)  # the oldest finished job first: a stable order

    def shutdown(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


class RayExecutor:
    """``--executor ray``: each unit is a Ray task of one CPU. ``address`` (``--ray-address``, else
    ``RAY_ADDRESS``) joins a running cluster; with neither, a local Ray starts with ``workers`` CPUs."""

    def __init__(self, workers: int, address: str | None):
        try:
            import ray
        except ImportError:
            raise UsageError("--executor ray needs Ray: pip install -e '.[ray]'") from None
        self.ray = ray
        address = address or os.environ.get("RAY_ADDRESS") or None
        if not ray.is_initialized():
            kwargs = {"address": address} if address else {"num_cpus": workers}
            gl = {k: os.environ[k] for k in ("MUJOCO_GL", "PYOPENGL_PLATFORM") if k in os.environ}
            kwargs["runtime_env"] = {"env_vars": gl}  # the videos' GL backend, on every worker
            try:
                ray.init(**kwargs, include_dashboard=False, log_to_driver=False, configure_logging=False)
            except ConnectionError as exc:
                raise UsageError(f"cannot reach the Ray cluster at {address}: {exc}") from None
        self.remote = {}
        self.slots = 2 * max(1, int(ray.cluster_resources().get("CPU", workers)))  # a queue ahead of the workers

    def submit(self, fn, *args) -> futures.Future:
        if fn not in self.remote:
            self.remote[fn] = self.ray.remote(num_cpus=1, max_retries=0)(fn)
        return self.remote[fn].remote(*args).future()

    def wait_one(self, jobs: list[futures.Future]) -> futures.Future:
        done, _ = futures.wait(jobs, return_when=futures.FIRST_COMPLETED)
        return min(done, key=jobs.index)

    def shutdown(self) -> None:
        pass  # a cluster is left running; the local Ray stops with this process


def make_executor(name: str, workers: int, address: str | None = None):
    if name not in EXECUTORS:
        raise UsageError(f"--executor must be one of {', '.join(EXECUTORS)}, got {name!r}")
    if workers < 1:
        raise UsageError(f"--workers must be ≥ 1, got {workers}")
    if name == "ray":
        return RayExecutor(workers, address)
    if address:
        raise UsageError("--ray-address needs --executor ray")
    return InlineExecutor() if workers == 1 else PoolExecutor(workers)
