"""The project's file format: an npz archive of plain arrays plus a JSON header (no pickle).

Shared by data sets (:mod:`gpfl_drake.data`) and model files (:mod:`gpfl_drake.gp_model`).
Loading never executes code from the file (``allow_pickle=False``); writing is atomic.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gpfl_drake import __version__


def write(path, header: dict, arrays: dict) -> Path:
    """Write ``header`` (JSON-able) and ``arrays`` to ``path`` via a temporary file, so that a
    reader never sees a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, header=np.array(json.dumps(header)), **arrays)
    tmp.replace(path)
    return path


def read(path, fmt: str, version: int, error: type[Exception], what: str) -> tuple[dict, dict]:
    """``(header, arrays)`` of a file written by :func:`write` with header format ``fmt``.

    Raises FileNotFoundError for a missing file and ``error`` (naming the file) for a file of
    another format, of a format version newer than ``version``, or that cannot be read at all
    (truncated, corrupt, not an npz).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    try:
        with open(path, "rb") as f, np.load(f, allow_pickle=False) as z:
            header = json.loads(str(z["header"]))
            if header.get("format") != fmt:
                raise error(f"{path}: not a gpfl_drake {what} (format {header.get('format')!r})")
            found = header.get("format_version")
            if isinstance(found, bool) or not isinstance(found, int) or found < 1:
                raise error(f"{path}: {what} has no valid format_version (got {found!r}; expected an integer 1..{version})")
            if found > version:
                raise error(f"{path}: {what} format version {found} is newer than this gpfl_drake {__version__} reads "
                            f"(up to {version}); upgrade gpfl_drake")
            arrays = {k: z[k] for k in z.files if k != "header"}
    except error:
        raise
    except Exception as exc:  # zipfile.BadZipFile, CRC errors, EOFError, KeyError, JSONDecodeError, ValueError
        raise error(f"{path}: corrupt or truncated {what} ({type(exc).__name__}: {exc})") from exc
    return header, arrays
