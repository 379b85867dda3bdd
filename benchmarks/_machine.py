"""What machine a benchmark ran on, so that runs on different (or differently loaded) machines compare.

Shared by the benchmark scripts (run as ``python benchmarks/<script>.py``, so this directory is on
``sys.path``).
"""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path

import numpy as np


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def speed_probe_ms(repeats: int = 300) -> float:
    """Median wall time of one fixed numpy workload: ``exp(A @ B)``, A [5000, 21], B [21, 9] (seeded).

    It is the shape of one plain GP evaluation at the 9 query points of GP-FL-DCE, so it tracks the
    machine's speed for this kind of work: a run whose probe is 3× slower ran on a 3× slower (or
    busier) machine.
    """
    rng = np.random.default_rng(0)
    A, B = rng.normal(size=(5000, 21)), rng.normal(0, 0.1, size=(21, 9))
    np.exp(A @ B)
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        np.exp(A @ B)
        samples.append(time.perf_counter() - start)
    return float(np.median(samples) * 1e3)


def machine_record() -> dict:
    """CPU, core count, load average and the speed probe, for a benchmark's JSON."""
    return {"cpu": cpu_name(), "cpu_count": os.cpu_count(), "load_average": list(os.getloadavg()),
            "speed_probe_ms": speed_probe_ms(), "speed_probe": "median of exp(A @ B), A [5000, 21], B [21, 9], numpy"}
