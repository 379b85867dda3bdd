"""Competing busy processes for the control benchmark's load test (``bench_control.py --load K``).

:class:`BusyLoad` starts ``K`` processes that each keep one core busy (``while True: pass``), and
stops them when its ``with`` block ends — normally, by an exception, or by Ctrl-C. Three things
bound their life, so that none outlives the benchmark:

1. the ``with`` block: on exit each process is terminated, then killed if it has not ended within
   a second, and waited for;
2. a deadline: each process ends itself after ``limit_s`` seconds, whatever happens to its parent;
3. Linux only: each asks the kernel (``prctl(PR_SET_PDEATHSIG, SIGKILL)``) to be killed when its
   parent dies, and ends at once if the parent is already gone (a parent killed by SIGKILL runs
   no clean-up code of its own).

Each runs as an ordinary (SCHED_OTHER) process allowed on every CPU, even when the benchmark has
pinned itself or taken SCHED_FIFO (``--pin``, ``--fifo``), which its children would inherit.

Shared by the benchmark scripts (run as ``python benchmarks/<script>.py``, so this directory is on
``sys.path``).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

#: The busy process: spins until its deadline; on Linux, dies with its parent.
_BUSY = r"""
import os, sys, time
parent, deadline = int(sys.argv[1]), time.monotonic() + float(sys.argv[2])
try:
    import ctypes
    ctypes.CDLL(None, use_errno=True).prctl(1, 9)  # PR_SET_PDEATHSIG = 1, SIGKILL = 9
except (OSError, AttributeError):
    pass
if os.getppid() != parent:
    sys.exit(0)  # the parent died before the line above took effect
try:  # compete as an ordinary process on every CPU, whatever the benchmark set for itself (--pin, --fifo)
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    os.sched_setaffinity(0, range(os.cpu_count()))
except (AttributeError, OSError):
    pass
print("busy", flush=True)
while time.monotonic() < deadline:
    for _ in range(100_000):
        pass
"""


class BusyLoad:
    """``processes`` busy processes, each ending itself after ``limit_s`` seconds at the latest.

    Use as a context manager; :meth:`start` returns once every process runs its busy loop.
    ``processes=0`` starts nothing (a quiet run through the same code).
    """

    def __init__(self, processes: int, limit_s: float = 600.0):
        if isinstance(processes, bool) or not isinstance(processes, int) or processes < 0:
            raise ValueError(f"processes must be a non-negative int, got {processes!r}")
        if not limit_s > 0:
            raise ValueError(f"limit_s must be positive, got {limit_s!r}")
        self.processes, self.limit_s = processes, float(limit_s)
        self._procs: list[subprocess.Popen] = []

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self._procs]

    def start(self) -> "BusyLoad":
        try:
            for _ in range(self.processes):
                self._procs.append(subprocess.Popen([sys.executable, "-c", _BUSY, str(os.getpid()), repr(self.limit_s)],
                                                    stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, text=True))
            for p in self._procs:  # each has printed once it spins
                if p.stdout.readline().strip() != "busy":
                    raise RuntimeError(f"busy process {p.pid} did not start (exit code {p.poll()})")
        except BaseException:
            self.stop()
            raise
        return self

    def running(self) -> int:
        """How many of the processes still run."""
        return sum(p.poll() is None for p in self._procs)

    def stop(self) -> None:
        """Terminate, then kill, every process still running, and wait for each."""
        for p in self._procs:
            if p.poll() is None:
                p.terminate()
        deadline = time.monotonic() + 1.0
        for p in self._procs:
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            if p.stdout is not None:
                p.stdout.close()
        self._procs = []

    def __enter__(self) -> "BusyLoad":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def _cpu_seconds() -> tuple[float, float] | None:
    """``(busy, steal)``: CPU seconds all processes have spent busy since boot, and those a
    hypervisor took from this machine's CPUs (``/proc/stat``; None where there is none)."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
    except (OSError, IndexError):
        return None
    user, nice, system, idle, iowait, irq, softirq, steal = (int(x) for x in fields[1:9])
    tick = os.sysconf("SC_CLK_TCK")
    return (user + nice + system + irq + softirq) / tick, steal / tick


class OtherCpu:
    """How many cores *other* processes kept busy while the ``with`` block ran.

    ``(Δ busy CPU time of the machine − Δ this process − Δ its reaped children) / Δ wall time``, from
    ``/proc/stat`` and ``getrusage`` (the busy processes of a :class:`BusyLoad` count as this
    benchmark's once stopped inside the block). ``cores`` is None without ``/proc/stat``; the
    kernel's tick accounting makes it good to a few hundredths of a core over seconds.
    ``steal_ms_per_s``: the CPU time a hypervisor took from this (virtual) machine, per second of
    wall time, summed over its CPUs — time in which no process of the machine ran at all.
    """

    def __enter__(self) -> "OtherCpu":
        self._start = (time.monotonic(), _cpu_seconds(), _own_seconds())
        self.cores = self.steal_ms_per_s = None
        return self

    def __exit__(self, *exc) -> None:
        t0, cpu0, own0 = self._start
        cpu1, wall = _cpu_seconds(), time.monotonic() - t0
        if cpu0 is not None and cpu1 is not None:
            self.cores = round(max(0.0, (cpu1[0] - cpu0[0]) - (_own_seconds() - own0)) / wall, 3)
            self.steal_ms_per_s = round(1e3 * (cpu1[1] - cpu0[1]) / wall, 2)


def _own_seconds() -> float:
    import resource

    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime
