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

An engine is checked when it is made: at most :data:`WORKERS_PER_CORE` local workers per core of
this machine, and a scheduler address of the backend's form (Dask: ``[tcp://]HOST:PORT``; Ray:
``auto``, ``local`` or ``[ray://]HOST:PORT``). :meth:`Engine.check_available` imports the
backend's packages, so that a missing one is found before any model is trained.
"""

from __future__ import annotations

import importlib
import os
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable, Iterable, Iterator
from urllib.parse import urlsplit

import joblib

from gpfl_drake.validation import integer

#: Engine names (``--backend``).
BACKENDS = ("joblib", "dask", "ray")
#: Local worker processes per core at most: more only wait for a core, each with its own memory.
WORKERS_PER_CORE = 4
#: Address schemes of a Dask scheduler (``distributed``'s comm protocols).
DASK_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx")
#: What each backend needs installed (the ``cluster`` extra): module → what it is.
REQUIREMENTS = {"joblib": (), "dask": ("distributed", "joblib._dask"), "ray": ("ray", "ray.util.joblib")}


class EngineUnavailable(ValueError):
    """The engine's backend is not installed here (or does not import)."""


def max_workers() -> int:
    """The most local workers an engine may have: :data:`WORKERS_PER_CORE` per core of this machine."""
    return WORKERS_PER_CORE * (os.cpu_count() or 1)


def _host_port(address: str, schemes: tuple[str, ...], default: str) -> bool:
    """Whether ``address`` is ``[scheme://]HOST:PORT`` with a scheme of ``schemes`` and a port in 1-65535."""
    parts = urlsplit(address if "://" in address else f"{default}://{address}")
    try:
        port = parts.port
    except ValueError:
        return False
    return (parts.scheme in schemes and bool(parts.hostname) and port is not None and 0 < port < 65536
            and not parts.path and not parts.query and not parts.fragment and not parts.username)


def check_scheduler(backend: str, address: str) -> str:
    """``address`` if it is a scheduler address of ``backend``'s form (see the module notes), else a ValueError."""
    if backend == "dask":
        if not _host_port(address, DASK_SCHEMES, "tcp"):
            raise ValueError(f"scheduler {address!r} is not a Dask scheduler address: expected [SCHEME://]HOST:PORT with SCHEME "
                             f"one of {list(DASK_SCHEMES)} (default tcp) and PORT in 1-65535, e.g. tcp://10.0.0.5:8786")
    elif address not in ("auto", "local") and not _host_port(address, ("ray",), "ray"):
        raise ValueError(f"scheduler {address!r} is not a Ray address: expected auto, local, or [ray://]HOST:PORT with PORT "
                         "in 1-65535, e.g. 10.0.0.5:6379")
    return address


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
        if self.workers > max_workers():
            raise ValueError(f"workers {self.workers} is more than {WORKERS_PER_CORE} per core: this machine has "
                             f"{os.cpu_count() or 1} cores, so at most {max_workers()} local workers")
        if self.scheduler is not None:
            if self.backend == "joblib" or not isinstance(self.scheduler, str) or not self.scheduler:
                raise ValueError(f"a scheduler address is for the dask or ray backend, got {self.scheduler!r} with {self.backend!r}")
            check_scheduler(self.backend, self.scheduler)

    def check_available(self) -> None:
        """Import what the backend needs (:data:`REQUIREMENTS`), or raise :class:`EngineUnavailable`
        naming the package and how to install it; call it before any work."""
        for module in REQUIREMENTS[self.backend]:
            try:
                importlib.import_module(module)
            except Exception as exc:  # not installed, or broken: either way it cannot run the tasks
                raise EngineUnavailable(f"the {self.backend} backend needs {module.split('.')[0]}, which does not import here ({exc}); "
                                        'install the cluster extra (pip install -e ".[cluster]") or choose another backend') from None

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
