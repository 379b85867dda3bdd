"""Generated numba kernels as real files, so that numba's ``cache=True`` keeps their machine code
between processes (compiling the control-loop passes takes 10-20 s per kernel on a slow machine).

:func:`load` writes the generated source to ``<cache>/<name>_<sha256 of source>.py`` (atomically,
if absent) and runs *the generated text itself* — never the file, nor any bytecode beside it —
under that file name, which is what numba keys its cache on; numba stores the compiled code in
``__pycache__`` beside the file and reuses it while the file and numba are unchanged.

The cache folder is ``$GPFL_DRAKE_KERNEL_CACHE`` if set, else ``~/.cache/gpfl_drake/kernels``;
``GPFL_DRAKE_KERNEL_CACHE=off`` compiles in memory every time. numba's cache files are pickles, so
the folder must be private: it is created with mode 0700, and a folder (or its ``__pycache__``)
that another user owns or that others may write is not used. A folder that cannot be used, or a
cache entry that fails to load, is reported once and the kernel is compiled in memory.

numba decides itself where the machine code goes (``__pycache__`` beside the file, or
``$NUMBA_CACHE_DIR``, or a user-wide folder when ``__pycache__`` cannot be written). Whatever it
chose is checked before anything is loaded from it (:func:`_check_cache_path`): the folder must
be ours and writable by nobody else, every folder above it must belong to us or to root and be
writable by nobody else unless it is sticky (as ``/tmp``), and every cache file of the kernel in
it must be ours. Otherwise caching is off for that kernel in this run, with a warning.
"""

from __future__ import annotations

import hashlib
import os
import stat
import sys
import tempfile
import types
import warnings
from pathlib import Path
from typing import Callable

ENV = "GPFL_DRAKE_KERNEL_CACHE"


class _Unusable(Exception):
    """The cache folder cannot be trusted or written."""


def cache_dir() -> Path | None:
    """The kernel cache folder, or None when caching is off."""
    value = os.environ.get(ENV)
    if value is not None and value.strip().lower() in ("off", "0", "none", ""):
        return None
    if value:
        return Path(value).expanduser()
    import numba

    return Path.home() / ".cache" / "gpfl_drake" / "kernels" / f"numba-{numba.__version__}"


def _private_folder(folder: Path) -> None:
    """Create ``folder`` (0700) and check that it and its ``__pycache__`` are ours and not writable by others."""
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    for path in (folder, folder / "__pycache__"):
        if not path.exists():
            continue
        info = path.stat()
        if hasattr(os, "getuid") and info.st_uid != os.getuid():
            raise _Unusable(f"{path} belongs to another user")
        if info.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
            raise _Unusable(f"{path} is writable by other users")


def _check_cache_path(path: Path, stem: str) -> None:
    """Raise :class:`_Unusable` unless numba's cache folder ``path`` is safe to load pickles from."""
    uid = os.getuid() if hasattr(os, "getuid") else None
    path = Path(os.path.abspath(path))
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        return  # nothing to load yet; numba creates it (with our umask) when it saves
    if not stat.S_ISDIR(info.st_mode):
        raise _Unusable(f"numba's cache folder {path} is not a folder")
    if uid is not None and info.st_uid != uid:
        raise _Unusable(f"numba's cache folder {path} belongs to another user")
    if info.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise _Unusable(f"numba's cache folder {path} is writable by other users")
    for parent in path.parents:
        pinfo = os.stat(parent)
        if uid is not None and pinfo.st_uid not in (uid, 0):
            raise _Unusable(f"{parent}, above numba's cache folder {path}, belongs to another user")
        if pinfo.st_mode & (stat.S_IWGRP | stat.S_IWOTH) and not pinfo.st_mode & stat.S_ISVTX:
            raise _Unusable(f"{parent}, above numba's cache folder {path}, is writable by other users")
    for entry in path.glob(f"{stem}.*"):
        einfo = os.lstat(entry)
        if uid is not None and einfo.st_uid != uid:
            raise _Unusable(f"cache file {entry} belongs to another user")
        if not stat.S_ISREG(einfo.st_mode):
            raise _Unusable(f"cache file {entry} is not a regular file")


def _cache_paths(module) -> set[Path]:
    """The folders numba's dispatchers in ``module`` will load their cache from."""
    found = set()
    for value in vars(module).values():
        cache = getattr(value, "_cache", None)
        path = getattr(cache, "cache_path", None)
        if path is not None:
            found.add(Path(path))
    return found


def _write_atomically(path: Path, text: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _run(source: str, module_name: str, filename: str, cache: bool):
    """A module from the generated ``source`` itself (``filename`` is only its name for numba)."""
    module = types.ModuleType(module_name)
    module.__file__ = filename
    module.__dict__["CACHE"] = cache
    sys.modules[module_name] = module  # numba's cache locates functions through their module
    exec(compile(source, filename, "exec"), module.__dict__)  # our own generated text
    return module


def load(name: str, source: str, warm_up: Callable | None = None):
    """The generated ``source`` as a module, its numba functions disk-cached when the cache is usable.

    ``warm_up(module)`` is called once (it should call the kernels with the argument types they
    will get), so that a damaged cache entry is found here and replaced by an in-memory build.
    """
    digest = hashlib.sha256(source.encode()).hexdigest()[:16]
    module_name = f"gpfl_drake._kernels.{name}_{digest}"
    problem = None
    try:
        folder = cache_dir()
        if folder is not None:
            _private_folder(folder)
            path = folder / f"{name}_{digest}.py"
            if not (path.is_file() and path.read_bytes() == source.encode()):
                _write_atomically(path, source.encode())  # a file with other content is replaced
            module = _run(source, module_name, str(path), cache=True)
            where = _cache_paths(module)  # where numba will read its pickles from
            for folder_ in where:
                _check_cache_path(folder_, path.stem)
            try:
                if warm_up is not None:
                    warm_up(module)
                return module
            except Exception as exc:  # a truncated or foreign numba cache entry
                for folder_ in where:
                    for stale in folder_.glob(f"{path.stem}.*"):
                        stale.unlink(missing_ok=True)
                problem = f"cache entry for {path.name} failed to load ({type(exc).__name__}: {exc}); removed it"
    except (OSError, RuntimeError, ValueError, _Unusable) as exc:
        problem = f"kernel cache not usable ({type(exc).__name__}: {exc})"
    if problem is not None:
        warnings.warn(f"gpfl_drake: {problem}; compiling in memory (set {ENV}=off to silence this)", RuntimeWarning, stacklevel=3)
    module = _run(source, module_name, f"<gpfl_drake kernel {name}>", cache=False)
    if warm_up is not None:
        warm_up(module)
    return module
