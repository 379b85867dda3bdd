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
counted as damaged, and its task counts as not done; the writer first ends such a line, so that the
next row starts on a line of its own. A row that parses but cannot be summarized (:func:`row_problem`:
status "ok" without metrics of the form above, status "error" without an error) is read as an error
row of type :data:`INVALID`, so that it is counted apart and run again by a retry of the errors.
When a task has several rows (an error retried), the last one counts. One sweep at a time may
write a file: the writer holds an exclusive ``flock`` on it.

The file is opened without following a symbolic link (``O_NOFOLLOW``), without blocking
(``O_NONBLOCK``: a FIFO does not hang the sweep), and used only if it is a regular file (``fstat``
after the open); anything else is refused with :class:`ResultsPathError`.
"""

from __future__ import annotations

import errno
import json
import math
import os
import stat
from pathlib import Path

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None


class ResultsBusy(RuntimeError):
    """Another sweep is writing this results file."""


class ResultsPathError(ValueError):
    """The results path is a symbolic link, or something other than a regular file."""


#: The error type of a row read back that cannot be summarized (:func:`row_problem`).
INVALID = "InvalidRow"

_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISLNK, "a symbolic link"))


def _kind(mode: int) -> str:
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def _not_regular(path, kind: str) -> ResultsPathError:
    return ResultsPathError(f"the results file {path} is {kind}, not a regular file: remove it or choose another --out")


def check_results_path(path) -> None:
    """Raise :class:`ResultsPathError` if ``path`` exists and is not a regular file (a symbolic link
    included); before any work, without opening it."""
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise ResultsPathError(f"the results file {path} cannot be examined ({exc.strerror or exc})") from None
    if not stat.S_ISREG(info.st_mode):
        raise _not_regular(path, _kind(info.st_mode))


def _open(path, flags: int, mode: int = 0o644) -> int:
    """A descriptor of the regular file ``path`` opened with ``flags``, never through a symbolic
    link and never blocking on a FIFO; :class:`ResultsPathError` for anything else."""
    extra = getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags | extra, mode)
    except OSError as exc:
        if exc.errno in (errno.ELOOP, errno.EMLINK) and os.path.islink(path):
            raise _not_regular(path, "a symbolic link") from None
        if exc.errno in (errno.EISDIR, errno.ENXIO, errno.EOPNOTSUPP):
            try:
                kind = _kind(os.lstat(path).st_mode)
            except OSError:
                kind = "not a regular file"
            raise _not_regular(path, kind) from None
        raise
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise _not_regular(path, _kind(info.st_mode))
        if fcntl is not None and getattr(os, "O_NONBLOCK", 0):  # a regular file: back to ordinary (blocking) writes
            fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) & ~os.O_NONBLOCK)
    except BaseException:
        os.close(fd)
        raise
    return fd


def _read(fd: int) -> bytes:
    """The whole file behind ``fd``, read from its start whatever its offset."""
    chunks, offset = [], 0
    while True:
        chunk = os.pread(fd, 1 << 20, offset)
        if not chunk:
            return b"".join(chunks)
        chunks.append(chunk)
        offset += len(chunk)


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and not math.isnan(value)


def row_problem(row: dict) -> str | None:
    """Why ``row`` (a dict with a task id and a status) cannot be summarized, or None when it can:
    a string label and a config table; for status "error" an error with a type and a message; for
    status "ok" metrics with ``failed`` (True or False), ``failure_time`` (a finite time >= 0 when
    failed, else that or None), ``worst_max_error_after_deg`` (a number >= 0, infinity included; None
    only when failed) and ``failure_bound`` (a finite number > 0)."""
    if not isinstance(row.get("label"), str):
        return f"label {row.get('label')!r} is not a string"
    if not isinstance(row.get("config"), dict):
        return f"config {row.get('config')!r} is not a table"
    if row["status"] == "error":
        error = row.get("error")
        if not (isinstance(error, dict) and isinstance(error.get("type"), str) and isinstance(error.get("message"), str)):
            return f"status 'error' with error {error!r}, not a type and a message"
        return None
    metrics = row.get("metrics")
    if not isinstance(metrics, dict):
        return f"status 'ok' with metrics {metrics!r}, not a table"
    failed, time, worst, bound = (metrics.get(k) for k in ("failed", "failure_time", "worst_max_error_after_deg", "failure_bound"))
    if not isinstance(failed, bool):
        return f"metrics.failed {failed!r} is not true or false"
    if (failed or time is not None) and not (_number(time) and math.isfinite(time) and time >= 0):
        return f"metrics.failure_time {time!r} is not a finite time >= 0{' of a failed run' if failed else ''}"
    if (not failed or worst is not None) and not (_number(worst) and worst >= 0):
        return f"metrics.worst_max_error_after_deg {worst!r} is not a number >= 0"
    if not (_number(bound) and math.isfinite(bound) and bound > 0):
        return f"metrics.failure_bound {bound!r} is not a finite number > 0"
    return None


def encode(row: dict) -> bytes:
    """One row as one line of JSON (NaN and infinity are refused: rows hold None for them)."""
    return (json.dumps(row, sort_keys=True, allow_nan=False, separators=(",", ":")) + "\n").encode()


def as_invalid(row: dict, problem: str, **fields) -> dict:
    """``row`` as an error row of type :data:`INVALID` saying ``problem`` (``fields`` replace its own)."""
    return {**row, "status": "error", "metrics": None, **fields,
            "error": {"type": INVALID, "message": f"this row cannot be summarized: {problem}", "traceback": ""}}


def parse_rows(data: bytes) -> tuple[dict, int]:
    """``({task_id: last row}, number of damaged lines skipped)`` of a results file's bytes; a row
    that cannot be summarized is read as an error row of type :data:`INVALID` (see the module notes)."""
    rows, damaged = {}, 0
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
        problem = row_problem(row)
        rows[row["task_id"]] = row if problem is None else as_invalid(row, problem)
    return rows, damaged


def read_rows(path) -> tuple[dict, int]:
    """``({task_id: last row}, number of damaged lines skipped)`` of the file at ``path`` (empty if
    absent); :class:`ResultsPathError` if it is a symbolic link or not a regular file."""
    try:
        fd = _open(path, os.O_RDONLY)
    except FileNotFoundError:
        return {}, 0
    try:
        return parse_rows(_read(fd))
    finally:
        os.close(fd)


class ResultsWriter:
    """Appends rows to ``path`` (see the module notes); use as a context manager."""

    def __init__(self, path):
        self.path = Path(path)
        self._fd = None

    def __enter__(self) -> "ResultsWriter":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = _open(self.path, os.O_RDWR | os.O_APPEND | os.O_CREAT)
        try:
            if fcntl is not None:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    raise ResultsBusy(f"{self.path} is being written by another sweep; wait for it or choose another --out") from None
            size = os.fstat(fd).st_size
            if size:
                torn = os.pread(fd, 1, size - 1) != b"\n"
                if torn:  # a killed writer's partial line: end it, so that the next row is a line of its own
                    os.write(fd, b"\n")
                    os.fsync(fd)
        except BaseException:
            os.close(fd)
            raise
        self._fd = fd
        return self

    def rows(self) -> tuple[dict, int]:
        """:func:`read_rows` of the file this writer holds (read through its descriptor)."""
        return parse_rows(_read(self._fd))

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
