"""Threads of the control step: one by default, two where a second core is the step's alone.

Every compiled pass of :mod:`gpfl_drake.fastpath` splits the training points into two fixed chunks
and adds their sums in chunk order. With ``threads=1`` (the default) the calling thread runs both
chunks; with ``threads=2`` numba's threads run them at once. The results are the same bits.

Two threads halve a pass only while both cores are free. When another process wants a core, the
scheduler parks one of the two threads for a time slice (several ms), and the step waits for its
chunk: measured with one busy process on a 2-core machine, the two-thread step's 99th percentile
went from 0.2 to 16-39 ms, the one-thread step's stayed below 0.5 ms (benchmarks/README.md). A
step is robust first and fast second, hence one thread unless the second core is reserved:

- one thread, any machine: nothing to set up;
- two threads on a robot PC: reserve two cores for the controller (``isolcpus=`` or a cpuset), pin
  the control thread to them (:func:`configure_control_thread`), give it SCHED_FIFO priority
  before numba starts its threads (they inherit it), and build the controller over
  :func:`with_threads` ``(model, 2)``.

``os.sched_setaffinity`` and ``os.sched_setscheduler`` act on the calling thread (Linux); SCHED_FIFO
needs root or ``CAP_SYS_NICE`` (``ulimit -r``), and Linux keeps 5 % of each second for other tasks
(``/proc/sys/kernel/sched_rt_runtime_us``) unless told otherwise.
"""

from __future__ import annotations

import os

from gpfl_drake.dynamics import InverseDynamicsModel
from gpfl_drake.fastpath._codegen import THREADS, check_threads

__all__ = ["THREADS", "ThreadedModel", "with_threads", "configure_control_thread"]


class ThreadedModel(InverseDynamicsModel):
    """A view of ``model`` whose step evaluator runs on ``threads`` threads; everything else is ``model``'s.

    Give it to a controller in place of the model (``ModelBasedController(with_threads(model, 2),
    ...)``): the choice then holds for that controller alone, while other controllers of the same
    model keep theirs. The evaluator shares the model's training constants.
    """

    def __init__(self, model, threads: int):
        threads = check_threads(threads)
        evaluator = model.evaluator()
        if not callable(getattr(evaluator, "with_threads", None)):
            raise TypeError(f"the step evaluator of {type(model).__name__} has no choice of threads (it is not a gpfl_drake.fastpath evaluator)")
        self._model = model
        self._evaluator = evaluator.with_threads(threads)
        self.threads = threads

    def evaluator(self):
        """The model's step evaluator on :attr:`threads` threads (built once, here)."""
        return self._evaluator

    # The model's own methods, named here so that the contract's defaults do not hide them.
    def inverse_dynamics(self, q, v, vdot):
        return self._model.inverse_dynamics(q, v, vdot)

    def components(self, q, v):
        return self._model.components(q, v)

    def components_torque(self, q, v, vdot):
        return self._model.components_torque(q, v, vdot)

    def __getattr__(self, name):  # only for names not found on the view itself
        if name.startswith("__") or name in ("_model", "_evaluator"):  # a half-built copy or unpickled view
            raise AttributeError(name)
        return getattr(self._model, name)

    def __repr__(self) -> str:
        return f"with_threads({self._model!r}, {self.threads})"


def with_threads(model, threads: int) -> ThreadedModel:
    """``model`` (a fitted GP model) with its step evaluator on ``threads`` threads (1 or 2)."""
    return ThreadedModel(model, threads)


def configure_control_thread(cpus=None, fifo_priority: int | None = None) -> dict:
    """Pin the calling thread to ``cpus`` and/or run it under SCHED_FIFO at ``fifo_priority`` (1-99).

    Call it in the control thread before the controller is built (numba's threads, started by the
    first two-thread pass, inherit both). Returns what holds afterwards:
    ``{"cpus": [...], "policy": "SCHED_FIFO" | "SCHED_OTHER" | ..., "refused": [reasons]}``; a
    setting the OS refuses (no permission, a CPU that does not exist) is named in ``refused``,
    never raised, so that the same program runs on a development machine.
    """
    refused = []
    if cpus is not None:
        try:
            os.sched_setaffinity(0, set(cpus))
        except (OSError, ValueError) as exc:
            refused.append(f"sched_setaffinity({sorted(set(cpus))}): {exc}")
    if fifo_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(fifo_priority)))
        except (OSError, ValueError) as exc:
            refused.append(f"SCHED_FIFO priority {fifo_priority}: {exc}")
    return {"cpus": sorted(os.sched_getaffinity(0)), "policy": _policy_name(os.sched_getscheduler(0)), "refused": refused}


def _policy_name(policy: int) -> str:
    for name in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR", "SCHED_BATCH", "SCHED_IDLE"):
        if getattr(os, name, None) == policy:
            return name
    return str(policy)
