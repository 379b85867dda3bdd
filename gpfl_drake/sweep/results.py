"""A sweep's results file: JSON Lines, one row per task, appended atomically, never rewritten.

Each row is one line written by a single ``os.write`` on a file opened with ``O_APPEND`` and
``fsync``\\ ed at once, by the parent process as results arrive, so an interruption (Ctrl-C, a
killed worker or parent) loses no finished row. A row holds::

    task_id            hash of the task's full configuration and the library version
    config             that configuration (gpfl_drake.sweep.tasks.Task.config)
    label              "GP-FL (SE)", "exact FL", ...
    version            gpfl_drake.__version__
    plant_fingerprint  of the controller plant
    model_key          the model's cache key (None for the exact baseline)
    status             "ok" or "error"
    metrics            failed, failure_time, max_error_after_deg (per joint), worst_max_error_after_deg,
                       worst_joint, rms_error_deg (per joint), peak_torque (per joint), max_peak_torque,
                       failure_bound, transient (None for an error)
    error              {type, message, traceback} of a task that raised (None when ok)
    run                what changes between identical runs: worker, threads, seconds, simulation_seconds,
                       realtime_factor, kernel_compilations

On reading, a line that is not a whole row (the torn last line of a killed writer) is skipped and
its task counts as not done; the writer first ends such a line, so that the next row starts on a
line of its own. When a task has several rows (an error retried), the last one counts. One sweep
at a time may write a file: the writer holds an exclusive ``flock`` on it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None


class ResultsBusy(RuntimeError):
    """Another sweep is writing this results file."""


def encode(row: dict) -> bytes:
    """One row as one line of JSON (NaN and infinity are refused: rows hold None for them)."""
    return (json.dumps(row, sort_keys=True, allow_nan=False, separators=(",", ":")) + "\n").encode()


def read_rows(path) -> tuple[dict, int]:
    """``({task_id: last row}, number of damaged lines skipped)`` of the file at ``path`` (empty if absent)."""
    rows, damaged = {}, 0
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        return rows, 0
    for line in data.split(b"\n"):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except ValueError:
            damaged += 1
            continue
        if not isinstance(row, dict) or not isinstance(row.get("task_id"), str) or row.get("status") not in ("ok", "error"):
            damaged += 1
            continue
        rows[row["task_id"]] = row
    return rows, damaged


class ResultsWriter:
    """Appends rows to ``path`` (see the module notes); use as a context manager."""

    def __init__(self, path):
        self.path = Path(path)
        self._fd = None

    def __enter__(self) -> "ResultsWriter":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            if fcntl is not None:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    raise ResultsBusy(f"{self.path} is being written by another sweep; wait for it or choose another --out") from None
            size = os.fstat(fd).st_size
            if size:
                with open(self.path, "rb") as f:
                    f.seek(size - 1)
                    torn = f.read(1) != b"\n"
                if torn:  # a killed writer's partial line: end it, so that the next row is a line of its own
                    os.write(fd, b"\n")
                    os.fsync(fd)
        except BaseException:
            os.close(fd)
            raise
        self._fd = fd
        return self

    def append(self, row: dict) -> None:
        """Write ``row`` as one line, in one ``write``, and ``fsync`` it."""
        data = encode(row)
        written = os.write(self._fd, data)
        if written != len(data):
            raise OSError(f"short write to {self.path}: {written} of {len(data)} bytes (disk full?)")
        os.fsync(self._fd)

    def __exit__(self, *exc) -> None:
        os.close(self._fd)
        self._fd = None
