"""Tests of benchmarks/_load.py, the control benchmark's busy processes: they run while asked and
always stop — at the end of the ``with`` block, when it raises or is interrupted, at their own
deadline, and (Linux) when the benchmark process itself is killed."""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from _load import BusyLoad  # noqa: E402


def alive(pid: int) -> bool:
    """The process exists and is not a zombie."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    except OSError:  # no /proc: ask the kernel
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True
    return state not in ("Z", "X")


def wait_gone(pids, timeout=5.0) -> list[int]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and any(alive(p) for p in pids):
        time.sleep(0.02)
    return [p for p in pids if alive(p)]


def test_processes_run_inside_the_block_and_stop_at_its_end():
    with BusyLoad(2) as load:
        pids = load.pids
        assert len(pids) == 2 and load.running() == 2
        assert all(alive(p) for p in pids)
    assert wait_gone(pids) == []
    assert load.running() == 0


@pytest.mark.parametrize("error", [RuntimeError, KeyboardInterrupt])
def test_processes_stop_when_the_block_raises(error):
    with pytest.raises(error):
        with BusyLoad(1) as load:
            pids = load.pids
            raise error("the benchmark failed")
    assert wait_gone(pids) == []


def test_zero_processes_is_a_quiet_run():
    with BusyLoad(0) as load:
        assert load.pids == [] and load.running() == 0


def test_a_process_ends_itself_at_its_deadline():
    load = BusyLoad(1, limit_s=0.3).start()
    try:
        (pid,) = load.pids
        assert wait_gone([pid], timeout=10.0) == []  # without stop()
    finally:
        load.stop()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_processes_die_with_a_killed_parent():
    """A benchmark killed by SIGKILL runs no clean-up; its busy processes still end (parent-death signal)."""
    parent = subprocess.Popen(
        [sys.executable, "-c", "import sys, os, signal; sys.path.insert(0, sys.argv[1]); from _load import BusyLoad; "
         "load = BusyLoad(2, limit_s=120).start(); print(*load.pids, flush=True); os.kill(os.getpid(), signal.SIGKILL)",
         str(Path(__file__).resolve().parents[1] / "benchmarks")], stdout=subprocess.PIPE, text=True)
    pids = [int(p) for p in parent.stdout.readline().split()]
    parent.wait(timeout=30)
    parent.stdout.close()
    assert len(pids) == 2
    assert wait_gone(pids) == []


def test_bad_arguments_are_refused():
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError):
            BusyLoad(bad)
    with pytest.raises(ValueError):
        BusyLoad(1, limit_s=0)


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or (os.cpu_count() or 1) < 2, reason="needs CPU affinity and 2 CPUs")
def test_processes_compete_on_every_cpu_even_when_the_benchmark_is_pinned():
    previous = os.sched_getaffinity(0)
    try:
        os.sched_setaffinity(0, {min(previous)})  # as --pin does; children inherit it
        with BusyLoad(1) as load:
            (pid,) = load.pids
            assert os.sched_getaffinity(pid) == set(range(os.cpu_count()))
            assert os.sched_getscheduler(pid) == os.SCHED_OTHER
    finally:
        os.sched_setaffinity(0, previous)


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or (os.cpu_count() or 1) < 2, reason="needs CPU affinity and 2 CPUs")
def test_processes_compete_on_the_cpus_given():
    cpu = max(os.sched_getaffinity(0))
    with BusyLoad(1, cpus=[cpu]) as load:
        (pid,) = load.pids
        assert os.sched_getaffinity(pid) == {cpu}
    with pytest.raises(ValueError, match="cpus"):
        BusyLoad(1, cpus=[])


@pytest.mark.skipif(not Path("/proc/stat").exists(), reason="needs /proc/stat")
def test_other_cpu_counts_the_busy_processes_as_the_benchmarks_own():
    """A busy process stopped inside the block is the benchmark's: its CPU time is subtracted."""
    import resource

    from _load import OtherCpu, _own_seconds

    def children():
        c = resource.getrusage(resource.RUSAGE_CHILDREN)
        return c.ru_utime + c.ru_stime

    own0, children0 = _own_seconds(), children()
    with OtherCpu() as others:
        with BusyLoad(1):
            time.sleep(0.8)
    spun = children() - children0  # the reaped busy process's CPU time (its share of a loaded machine)
    assert spun >= 0.1 and _own_seconds() - own0 >= spun  # counted as ours
    assert others.cores is not None and 0.0 <= others.cores <= os.cpu_count()


# -- StepProbe: what the kernel saw in one step ---------------------------------------------------
STAT = (b"cpu  26262 0 7112 46680 313 0 72 302 0 0\ncpu0 12696 0 1706 25771 27 0 33 152 0 0\n"
        b"cpu1 13566 0 5405 20909 285 0 38 150 0 0\nintr 217584 0 0 7 1\nctxt 4242\nbtime 1766072400\n"
        b"processes 900\nprocs_running 2\nsoftirq 9876 1 2 3\n")


def test_the_probe_parses_proc_files():
    from _load import parse_processor, parse_schedstat, parse_stat

    assert parse_schedstat(b"51285830 11591324 43\n") == (51285830, 11591324)
    assert parse_stat(STAT) == {"steal": [152, 150], "interrupts": 217584, "softirqs": 9876, "switches": 4242}
    # the name in parentheses may hold spaces and ')' itself; the CPU is field 39
    fields = ["S"] + [str(k) for k in range(4, 53)]  # fields 3 (the state), 4, ..., 52
    fields[39 - 3] = "1"
    assert parse_processor(f"4242 (py ) (x) {' '.join(fields)}\n".encode()) == 1
    for bad, parse in ((b"12\n", parse_schedstat), (b"intr 1\n", parse_stat)):
        with pytest.raises(ValueError):
            parse(bad)


@pytest.mark.skipif(not Path("/proc/thread-self/schedstat").exists(), reason="needs /proc/thread-self/schedstat")
def test_the_probe_tells_running_from_neither_running_nor_queued():
    """A step that spins is run time; one that sleeps is neither running nor queued (what steal
    looks like to the guest); the steal counters are one per CPU of the machine."""
    from _load import StepProbe

    probe = StepProbe()
    try:
        assert probe.available
        probe.before()
        start = time.perf_counter()
        while time.perf_counter() - start < 0.01:
            pass
        spun = probe.after()
        probe.before()
        time.sleep(0.01)
        slept = probe.after()
    finally:
        probe.close()
    assert spun["wall_ms"] >= 10 and spun["run_ms"] + spun["queued_ms"] >= 0.9 * spun["wall_ms"]
    assert slept["wall_ms"] >= 10 and slept["unaccounted_ms"] >= 0.9 * slept["wall_ms"] and slept["run_ms"] < 1
    assert spun["cpu"] in os.sched_getaffinity(0)
    cpu_lines = [line for line in Path("/proc/stat").read_text().splitlines() if line[:3] == "cpu" and line[3:4].isdigit()]
    assert len(spun["steal_ms"]) == len(slept["steal_ms"]) == len(cpu_lines)


def test_the_probe_reports_the_counters_differences(tmp_path):
    """after() on /proc files whose contents change between before() and after() by known amounts:
    the steal ticks per CPU (× the tick length), the machine's interrupts, softirqs and switches,
    the thread's queued time, its CPU and the rest of the wall time, each as it was written."""
    from _load import StepProbe

    def stat(steal0, steal1, intr, softirq, ctxt):
        return (f"cpu  1 0 1 1 0 0 0 {steal0 + steal1} 0 0\ncpu0 1 0 1 1 0 0 0 {steal0} 0 0\ncpu1 1 0 1 1 0 0 0 {steal1} 0 0\n"
                f"intr {intr} 0 1\nctxt {ctxt}\nbtime 1\nsoftirq {softirq} 1 2\n").encode()

    fields = ["S"] + ["0"] * 49
    files = {"schedstat": tmp_path / "schedstat", "stat": tmp_path / "stat", "thread": tmp_path / "thread_stat"}
    files["schedstat"].write_bytes(b"1000000 5000000 7\n")
    files["stat"].write_bytes(stat(152, 150, 217584, 9876, 4242))
    fields[39 - 3] = "1"
    files["thread"].write_bytes(f"42 (python) {' '.join(fields)}\n".encode())
    probe = StepProbe.__new__(StepProbe)  # the same object, reading these files instead of /proc
    probe._fds = [os.open(files[k], os.O_RDONLY) for k in ("schedstat", "stat", "thread")]
    probe.available, probe._before, probe._tick_ms = True, None, 10.0
    try:
        probe.before()
        files["schedstat"].write_bytes(b"1300000 7500000 9\n")  # 2.5 ms more queued
        files["stat"].write_bytes(stat(152, 153, 217684, 9883, 4254))  # cpu1: 3 ticks of steal
        reading = probe.after()
    finally:
        probe.close()
    assert reading["steal_ms"] == [0.0, 30.0]
    assert (reading["interrupts"], reading["softirqs"], reading["switches"]) == (100, 7, 12)
    assert reading["queued_ms"] == 2.5 and reading["cpu"] == 1
    assert abs(reading["unaccounted_ms"] - (reading["wall_ms"] - reading["run_ms"] - reading["queued_ms"])) <= 2e-3


def test_the_probe_names_queued_steps_preempted_and_unaccounted_ones_steal():
    from _load import StepProbe

    reading = {"wall_ms": 4.3, "run_ms": 0.3, "queued_ms": 4.0, "unaccounted_ms": 0.0}  # one time slice behind the busy process
    assert StepProbe.cause(reading) == "preempted"
    assert StepProbe.cause({**reading, "queued_ms": 0.05, "unaccounted_ms": 3.95}) == "steal"  # the virtual CPU stopped
    assert StepProbe.cause({**reading, "run_ms": 2.2, "queued_ms": 2.1}) is None  # ran half of it: ours
