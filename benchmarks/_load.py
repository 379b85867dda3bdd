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

Each runs as an ordinary (SCHED_OTHER) process allowed on every CPU (or on the CPUs given), even
when the benchmark has pinned itself or taken SCHED_FIFO (``--pin``, ``--fifo``), which its
children would inherit.

:class:`StepProbe` reads, before and after one step of the control thread, what the kernel saw: the thread's
CPU time, its time queued behind other tasks, the rest (the hypervisor's steal on a guest that
accounts it), the steal counters and the interrupts of the machine.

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
cpus = [int(c) for c in sys.argv[3].split(",")] if sys.argv[3] else range(os.cpu_count())
try:
    import ctypes
    ctypes.CDLL(None, use_errno=True).prctl(1, 9)  # PR_SET_PDEATHSIG = 1, SIGKILL = 9
except (OSError, AttributeError):
    pass
if os.getppid() != parent:
    sys.exit(0)  # the parent died before the line above took effect
try:  # compete as an ordinary process on every CPU, whatever the benchmark set for itself (--pin, --fifo)
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    os.sched_setaffinity(0, cpus)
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
    ``processes=0`` starts nothing (a quiet run through the same code). ``cpus``: the CPUs they may
    run on (default: every CPU), e.g. the control thread's own, to load that core alone.
    """

    def __init__(self, processes: int, limit_s: float = 600.0, cpus=None):
        if isinstance(processes, bool) or not isinstance(processes, int) or processes < 0:
            raise ValueError(f"processes must be a non-negative int, got {processes!r}")
        if not limit_s > 0:
            raise ValueError(f"limit_s must be positive, got {limit_s!r}")
        if cpus is not None:
            cpus = sorted({int(c) for c in cpus})
            if not cpus or cpus[0] < 0:
                raise ValueError(f"cpus must be a non-empty set of CPU numbers, got {cpus!r}")
        self.processes, self.limit_s, self.cpus = processes, float(limit_s), cpus
        self._procs: list[subprocess.Popen] = []

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self._procs]

    def start(self) -> "BusyLoad":
        try:
            for _ in range(self.processes):
                self._procs.append(subprocess.Popen([sys.executable, "-c", _BUSY, str(os.getpid()), repr(self.limit_s),
                                                     ",".join(map(str, self.cpus or ()))],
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


def parse_schedstat(text: bytes) -> tuple[int, int]:
    """``(run_ns, queued_ns)`` from ``/proc/<pid>/task/<tid>/schedstat`` (``run wait timeslices``):
    the nanoseconds the thread has run on a CPU, and those it waited runnable on a run queue."""
    fields = text.split()
    if len(fields) < 2:
        raise ValueError(f"schedstat: expected 'run_ns wait_ns timeslices', got {text[:80]!r}")
    return int(fields[0]), int(fields[1])


def parse_stat(text: bytes) -> dict:
    """From ``/proc/stat``: ``steal`` (per CPU, in clock ticks: the 8th number of each ``cpuN``
    line), ``interrupts`` and ``softirqs`` (the machine's totals since boot, first number of the
    ``intr`` and ``softirq`` lines) and ``switches`` (``ctxt``)."""
    steal, totals = {}, {}
    for line in text.split(b"\n"):
        name, _, rest = line.partition(b" ")
        if name.startswith(b"cpu") and name[3:].isdigit():
            steal[int(name[3:])] = int(rest.split()[7])
        elif name in (b"intr", b"softirq", b"ctxt"):
            totals[name.decode()] = int(rest.split(maxsplit=1)[0])
    if not steal or len(totals) < 3:
        raise ValueError(f"/proc/stat: no cpuN, intr, softirq or ctxt lines in {text[:80]!r}")
    return {"steal": [steal[k] for k in sorted(steal)], "interrupts": totals["intr"], "softirqs": totals["softirq"],
            "switches": totals["ctxt"]}


def parse_processor(text: bytes) -> int:
    """The CPU a thread last ran on: field 39 of ``/proc/<pid>/task/<tid>/stat`` (after the name in parentheses)."""
    return int(text.rsplit(b")", 1)[1].split()[36])


class StepProbe:
    """What the kernel saw during one step of the calling thread, cheaply: :meth:`before` keeps the
    clocks and the raw bytes of the thread's ``schedstat`` and of ``/proc/stat`` (two ``pread``, ~10 µs, nothing
    parsed), :meth:`after` reads them again and gives, for the step:

    - ``run_ms``: the time the thread ran on a CPU (its CPU clock, ``time.thread_time_ns``: exact;
      ``schedstat``'s own run time of a running thread moves only at the scheduler's ticks);
      ``queued_ms``: the time it waited runnable behind another task (``schedstat``'s wait time,
      nanoseconds, brought up to date whenever the thread gets a CPU back);
    - ``unaccounted_ms``: the wall time between the two calls (``wall_ms``) less both: neither running nor queued. On a
      guest whose kernel subtracts the hypervisor's steal from its tasks' run time
      (``CONFIG_PARAVIRT_TIME_ACCOUNTING`` with a steal clock, as KVM gives), this is the steal
      that hit the step (the step never sleeps);
    - ``steal_ms``: each CPU's steal counter over the step (``/proc/stat``, in clock ticks of
      10 ms: a coarse cross-check; summed over many steps it is unbiased);
    - ``interrupts``, ``softirqs``, ``switches``: the machine's counts over the step (every CPU);
      with tick-based accounting (no ``CONFIG_IRQ_TIME_ACCOUNTING``) interrupt handling on the
      thread's CPU is counted as the thread's run time;
    - ``cpu``: the CPU the thread was on after the step.

    The thread's files are opened in the thread that creates the probe (``/proc/thread-self``).
    Where a file is missing (not Linux) :attr:`available` is False and :meth:`after` returns ``{}``.
    """

    def __init__(self):
        self._fds = []
        try:
            for path in ("/proc/thread-self/schedstat", "/proc/stat", "/proc/thread-self/stat"):
                self._fds.append(os.open(path, os.O_RDONLY))
            parse_schedstat(os.pread(self._fds[0], 256, 0)), parse_stat(os.pread(self._fds[1], 1 << 16, 0))
        except (OSError, ValueError):
            self.close()
        self.available = bool(self._fds)
        self._before = None
        self._tick_ms = 1e3 / os.sysconf("SC_CLK_TCK") if self.available else None

    def before(self) -> None:
        if self.available:
            self._before = (os.pread(self._fds[0], 256, 0), os.pread(self._fds[1], 1 << 16, 0), time.thread_time_ns(), time.perf_counter_ns())

    def after(self) -> dict:
        """The readings since :meth:`before` (see the class); ``wall_ms``: the time between the two."""
        if not self.available or self._before is None:
            return {}
        wall_ms = (time.perf_counter_ns() - self._before[3]) / 1e6
        cpu_ns, sched, stat = time.thread_time_ns(), os.pread(self._fds[0], 256, 0), os.pread(self._fds[1], 1 << 16, 0)
        (_, queued0), (_, queued1) = parse_schedstat(self._before[0]), parse_schedstat(sched)
        s0, s1 = parse_stat(self._before[1]), parse_stat(stat)
        run_ms, queued_ms = (cpu_ns - self._before[2]) / 1e6, (queued1 - queued0) / 1e6
        return {"wall_ms": round(wall_ms, 3), "run_ms": round(run_ms, 3), "queued_ms": round(queued_ms, 3),
                "unaccounted_ms": round(wall_ms - run_ms - queued_ms, 3),
                "steal_ms": [round((b - a) * self._tick_ms, 1) for a, b in zip(s0["steal"], s1["steal"])],
                **{k: s1[k] - s0[k] for k in ("interrupts", "softirqs", "switches")},
                "cpu": parse_processor(os.pread(self._fds[2], 4096, 0))}

    @staticmethod
    def cause(reading: dict) -> str | None:
        """Why a step of :meth:`after`'s ``reading`` took long, where the thread ran less than half
        of it: ``"preempted"`` (it waited queued behind another task more than it was neither
        running nor queued) or ``"steal"`` (the reverse: its virtual CPU was not running);
        None where it ran at least half the step (ours, in the guest's accounting)."""
        if reading["run_ms"] >= 0.5 * reading["wall_ms"]:
            return None
        return "preempted" if reading["queued_ms"] >= reading["unaccounted_ms"] else "steal"

    def close(self) -> None:
        for fd in self._fds:
            os.close(fd)
        self._fds = []
