"""Where a sweep's tasks run: joblib process workers on this machine, a Dask cluster, or Ray.

All three go through joblib's backend mechanism, so the tasks are the same functions everywhere:

- ``Engine("joblib", workers=N)`` (the default): joblib's ``loky`` process workers on this
  machine; one worker runs the tasks in this process, one after the other.
- ``Engine("dask", scheduler="tcp://host:8786")``: the workers of a running Dask distributed
  cluster (joblib's ``dask`` backend); without ``scheduler``, a ``LocalCluster`` of ``workers``
  processes on the loopback interface, closed at the end.
- ``Engine("ray", workers=N)``: Ray's joblib backend on a local ``ray.init(num_cpus=N)`` (on the
  loopback interface), or on the running cluster at ``scheduler`` (a Ray address).

:meth:`Engine.imap_unordered` yields each result as its task finishes (joblib's
``return_as="generator_unordered"``). A backend that cannot hand results out one by one (Ray's,
today) runs the tasks in waves of ``2 × workers`` and yields each wave as it completes, so an
interruption loses at most the wave in flight. Workers on other machines must see the same cache
folder (models, compiled kernels) at the same path, and have the same library installed.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable, Iterable, Iterator

import joblib

from gpfl_drake.validation import integer

#: Engine names (``--backend``).
BACKENDS = ("joblib", "dask", "ray")


@dataclass(frozen=True)
class Engine:
    """A backend (:data:`BACKENDS`), its number of local workers and, for Dask or Ray, a cluster address."""

    backend: str = "joblib"
    workers: int = 1
    scheduler: str | None = None

    def __post_init__(self):
        if self.backend not in BACKENDS:
            raise ValueError(f"unknown backend {self.backend!r}; choose from {list(BACKENDS)}")
        object.__setattr__(self, "workers", integer(self.workers, "workers", minimum=1))
        if self.scheduler is not None and (self.backend == "joblib" or not isinstance(self.scheduler, str) or not self.scheduler):
            raise ValueError(f"a scheduler address is for the dask or ray backend, got {self.scheduler!r} with {self.backend!r}")

    def threads_per_task(self) -> int:
        """numba and torch threads per task: this machine's cores shared among local workers; one on a cluster."""
        if self.backend == "joblib":
            return max(1, (os.cpu_count() or 1) // self.workers)
        return 1

    def describe(self) -> str:
        where = self.scheduler or f"{self.workers} local worker{'s' if self.workers > 1 else ''}"
        return f"{self.backend} ({where})"

    @contextmanager
    def _session(self):
        """joblib configured for this engine; yields the number of tasks that run at once."""
        if self.backend == "joblib":
            with joblib.parallel_config(backend="loky", n_jobs=self.workers):
                yield self.workers
        elif self.backend == "dask":
            from distributed import Client, LocalCluster

            cluster = None
            if self.scheduler is None:
                cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, host="127.0.0.1",
                                       dashboard_address="127.0.0.1:0")
            client = Client(self.scheduler or cluster)
            try:
                with joblib.parallel_config(backend="dask", n_jobs=-1):
                    yield max(1, sum(client.nthreads().values()))
            finally:
                client.close()
                if cluster is not None:
                    cluster.close()
        else:
            import ray
            from ray.util.joblib import register_ray

            started = not ray.is_initialized()
            if started:
                if self.scheduler:
                    ray.init(address=self.scheduler, log_to_driver=False)
                else:
                    ray.init(num_cpus=self.workers, include_dashboard=False, log_to_driver=False, _node_ip_address="127.0.0.1")
            register_ray()
            try:
                size = self.workers if not self.scheduler else int(ray.cluster_resources().get("CPU", 1))
                with joblib.parallel_config(backend="ray", n_jobs=size):
                    yield size
            finally:
                if started:
                    ray.shutdown()

    def imap_unordered(self, fn: Callable, items: Iterable[tuple]) -> Iterator:
        """``fn(*item)`` for every item, yielded as each finishes (see the module notes)."""
        items = list(items)
        if not items:
            return
        with self._session() as size:
            yield from as_finished(fn, items, size)


def as_finished(fn: Callable, items: list, size: int) -> Iterator:
    """``fn(*item)`` for every item on joblib's active backend, each as it finishes; on a backend
    that hands results out only all at once, in waves of ``2 × size`` items."""
    try:
        parallel = joblib.Parallel(return_as="generator_unordered", batch_size=1)
    except ValueError:  # this backend cannot hand out results one by one
        parallel = None
    if parallel is not None:
        yield from parallel(joblib.delayed(fn)(*item) for item in items)
        return
    wave = 2 * size
    with joblib.Parallel(batch_size=1) as waves:  # one pool for every wave
        for start in range(0, len(items), wave):
            yield from waves(joblib.delayed(fn)(*item) for item in items[start:start + wave])
