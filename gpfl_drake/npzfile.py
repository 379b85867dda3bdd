"""The project's file format: an npz archive of plain arrays plus a JSON header (no pickle).

Shared by data sets (:mod:`gpfl_drake.data`) and model files (:mod:`gpfl_drake.gp_model`).

Guarantees (each tested in ``tests/test_npzfile.py``):

- Loading never executes code from the file: arrays are read with ``allow_pickle=False`` and an
  array of Python objects is refused.
- Before anything is decompressed, every member's declared shape and dtype are read from its
  ``.npy`` header and the total is checked against a cap (:data:`MAX_BYTES`, 256 MiB by default;
  ``$GPFL_DRAKE_MAX_FILE_BYTES`` or ``max_bytes=`` override it), so a small file cannot make the
  reader allocate gigabytes. Every declared dimension counts, at least 1 each: an empty array of
  shape ``(k, 0)`` counts as ``k`` entries, so a huge dimension cannot hide behind a zero one. The
  JSON header itself may declare at most :data:`MAX_HEADER_BYTES`.
- A reader that sizes things by what the file declares (a model's number of outputs, say) checks
  those sizes before any array is read: :func:`read`'s ``check`` gets the header and every
  array's declared shape and dtype first.
- A writer never publishes a half-written file: it writes a temporary file with a unique name in
  the target's folder, ``fsync``s it, renames it over the target (atomic on POSIX) and ``fsync``s
  the folder. Concurrent writers of the same file each publish a complete file, the last one
  wins; a reader sees the old complete file or the new one. Temporary files left by killed
  writers (``.<name>.*.tmp``, older than an hour) are removed by the next writer of that file and
  are never read.
"""

from __future__ import annotations

import json
import math
import os
import secrets
import stat
import time
import zipfile
from pathlib import Path

import numpy as np

from gpfl_drake import __version__

#: Default cap on the total declared size of a file's arrays [bytes].
MAX_BYTES = 256 * 2**20
#: Cap on the declared size of a file's JSON header [bytes]: headers hold names and settings, not data.
MAX_HEADER_BYTES = 16 * 2**20
ENV_MAX_BYTES = "GPFL_DRAKE_MAX_FILE_BYTES"
#: Temporary files of killed writers older than this are removed [s].
STALE_SECONDS = 3600.0


def max_bytes() -> int:
    """The cap in force: ``$GPFL_DRAKE_MAX_FILE_BYTES`` if set (a positive integer), else :data:`MAX_BYTES`."""
    value = os.environ.get(ENV_MAX_BYTES)
    if value is None:
        return MAX_BYTES
    try:
        cap = int(value)
    except ValueError:
        raise ValueError(f"${ENV_MAX_BYTES} must be a positive integer number of bytes, got {value!r}") from None
    if cap <= 0:
        raise ValueError(f"${ENV_MAX_BYTES} must be a positive integer number of bytes, got {value!r}")
    return cap


def _remove_stale(path: Path) -> None:
    now = time.time()
    for tmp in path.parent.glob(f".{path.name}.*.tmp"):
        try:
            if now - tmp.stat().st_mtime > STALE_SECONDS:
                tmp.unlink()
        except OSError:
            pass  # another writer's, or already gone


def write(path, header: dict, arrays: dict) -> Path:
    """Write ``header`` (JSON-able) and ``arrays`` to ``path`` atomically (see the module notes)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale(path)
    fd, tmp = _create_temporary(path)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, header=np.array(json.dumps(header)), **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    try:
        folder = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return path
    try:
        os.fsync(folder)  # the rename itself survives a crash
    except OSError:
        pass
    finally:
        os.close(folder)
    return path


def _create_temporary(path: Path) -> tuple[int, str]:
    """A new file ``.<name>.<random>.tmp`` beside ``path``, open for writing, with mode 0644 less the
    umask (applied by the system: the process umask, shared by every thread, is never changed)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0) | getattr(os, "O_NOFOLLOW", 0)
    for _ in range(100):
        tmp = str(path.parent / f".{path.name}.{secrets.token_hex(8)}.tmp")
        try:
            return os.open(tmp, flags, 0o644), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"no unused temporary file name beside {path}")


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def _declared_size(shape: tuple) -> int:
    """The entries an array of ``shape`` counts against the cap: the product of its dimensions,
    each counted as at least 1 (exact Python integers, no overflow)."""
    return math.prod(max(int(s), 1) for s in shape)


def _check_declared_sizes(z: zipfile.ZipFile, path: Path, error, what: str, cap: int) -> dict:
    """Every member's declared ``(shape, dtype)`` by array name, after checking them against ``cap``."""
    total = 0
    declared = {}
    for info in z.infolist():
        if not info.filename.endswith(".npy"):
            raise error(f"{path}: {what} holds a member {info.filename!r} that is not an array")
        with z.open(info) as member:
            try:
                major, minor = np.lib.format.read_magic(member)
                if (major, minor) == (1, 0):
                    shape, _, dtype = np.lib.format.read_array_header_1_0(member)
                elif (major, minor) == (2, 0):
                    shape, _, dtype = np.lib.format.read_array_header_2_0(member)
                else:
                    raise ValueError(f"unknown .npy version {major}.{minor}")
            except ValueError as exc:
                raise error(f"{path}: {what} member {info.filename!r} has no valid array header ({exc})") from None
        if dtype.hasobject:
            raise error(f"{path}: {what} member {info.filename!r} holds Python objects (dtype {dtype}); "
                        "gpfl_drake files hold plain numbers only, and objects are never loaded")
        if any(not isinstance(s, int) or s < 0 for s in shape):
            raise error(f"{path}: {what} member {info.filename!r} declares an invalid shape {shape}")
        size = _declared_size(shape) * dtype.itemsize
        empty = " (an empty array: each dimension counted as at least 1)" if 0 in shape else ""
        if info.filename == "header.npy" and size > MAX_HEADER_BYTES:
            raise error(f"{path}: {what} declares a header of {size / 2**20:.1f} MiB (shape {shape}, {dtype}){empty}, "
                        f"more than the {MAX_HEADER_BYTES / 2**20:.0f} MiB a gpfl_drake header may hold")
        total += size
        if total > cap:
            raise error(f"{path}: {what} declares {total / 2**20:.1f} MiB of arrays (member {info.filename!r}: shape {shape}, "
                        f"{dtype}{empty}), more than the cap of {cap / 2**20:.1f} MiB; set ${ENV_MAX_BYTES} to read larger files")
        declared[info.filename[: -len(".npy")]] = (tuple(shape), dtype)
    return declared


def read(path, fmt: str, version: int, error: type[Exception], what: str, max_bytes_: int | None = None,
         check=None) -> tuple[dict, dict]:
    """``(header, arrays)`` of a file written by :func:`write` with header format ``fmt``.

    Raises FileNotFoundError for a missing file and ``error`` (naming the file and the reason) for
    something that is not a regular file (a folder, a FIFO, a device), a file of another format,
    of a format version newer than ``version``, arrays declaring more than the size cap (checked
    before decompressing, see :func:`max_bytes`), or a file that cannot be read at all
    (truncated, corrupt, not an npz).

    ``check(header, declared)``, when given, is called once the header is read and checked and
    before any other array is read: ``declared`` maps each array's name (the header's excluded) to
    its declared ``(shape, dtype)``. It refuses the file by raising ``error``.
    """
    path = Path(path)
    try:
        info = os.stat(path)  # follows symlinks: a link to a device is the device
    except FileNotFoundError:
        raise FileNotFoundError(f"{what} not found: {path}") from None
    except OSError as exc:
        raise error(f"{path}: cannot read this {what} ({exc.strerror or exc})") from None
    if not stat.S_ISREG(info.st_mode):
        raise error(f"{path}: is {_kind(info.st_mode)}, not a {what} file")
    cap = max_bytes() if max_bytes_ is None else max_bytes_
    try:
        with open(path, "rb") as f:
            with zipfile.ZipFile(f) as z:
                declared = _check_declared_sizes(z, path, error, what, cap)
            f.seek(0)
            with np.load(f, allow_pickle=False) as z:
                header = json.loads(str(z["header"]))
                if not isinstance(header, dict):
                    raise error(f"{path}: not a gpfl_drake {what} (its header is not a JSON object)")
                if header.get("format") != fmt:
                    raise error(f"{path}: not a gpfl_drake {what} (format {header.get('format')!r})")
                found = header.get("format_version")
                if isinstance(found, bool) or not isinstance(found, int) or found < 1:
                    raise error(f"{path}: {what} has no valid format_version (got {found!r}; expected an integer 1..{version})")
                if found > version:
                    raise error(f"{path}: {what} format version {found} is newer than this gpfl_drake {__version__} reads "
                                f"(up to {version}); upgrade gpfl_drake")
                if check is not None:
                    check(header, {k: v for k, v in declared.items() if k != "header"})
                arrays = {k: z[k] for k in z.files if k != "header"}
    except error:
        raise
    except zipfile.BadZipFile as exc:
        raise error(f"{path}: corrupt or truncated {what}: not a valid npz (zip) archive ({exc})") from None
    except KeyError:
        raise error(f"{path}: not a gpfl_drake {what}: it has no header") from None
    except Exception as exc:  # CRC errors, EOFError, JSONDecodeError, ValueError from numpy
        reason = str(exc)
        if "allow_pickle" in reason:  # never suggest loading pickles
            reason = "an array is stored as Python objects, which gpfl_drake never loads"
        raise error(f"{path}: corrupt or truncated {what} ({type(exc).__name__}: {reason})") from None
    return header, arrays
