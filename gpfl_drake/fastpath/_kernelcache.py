"""Generated numba kernels as real files, so that numba's ``cache=True`` keeps their machine code
between processes (compiling the control-loop passes takes 10-20 s per kernel on a slow machine).

:func:`load` writes the generated source to ``<cache>/<name>_<sha256 of source>.py`` (atomically,
if absent) and runs *the generated text itself* — never the file, nor any bytecode beside it —
under that file name, which is what numba keys its cache on; numba stores the compiled code in
``__pycache__`` beside the file and reuses it while the file and numba are unchanged.

The cache folder is ``$GPFL_DRAKE_KERNEL_CACHE`` if set, else ``~/.cache/gpfl_drake/kernels``;
``GPFL_DRAKE_KERNEL_CACHE=off`` compiles in memory every time. numba's cache files are pickles, so
everything in the cache is private whatever the umask: the folders the library creates (the cache
folder, the folders above it that did not exist, its ``__pycache__``, a missing folder of numba's
under ``$NUMBA_CACHE_DIR``) are created with mode 0700, the generated source and numba's cache
files with mode 0600. A folder of the library's own (its ``__pycache__``, and the folders of the
default location from ``~/.cache/gpfl_drake`` down) that is ours but writable by group or others
is made private (``chmod go-w``) rather than given up. A folder the user named, or one above the
cache, is not changed: if others may write it, or it belongs to another user, the cache is not
used, with a warning that says how to fix it. A cache entry that fails to load is reported once
and the kernel is compiled in memory.

numba decides itself where the machine code goes (``__pycache__`` beside the file, or
``$NUMBA_CACHE_DIR``, or a user-wide folder when ``__pycache__`` cannot be written). Whatever it
chose is checked before anything is loaded from it (:func:`_check_cache_path`): the folder must
be ours and writable by nobody else, every folder above it must belong to us or to root and be
writable by nobody else unless it is sticky (as ``/tmp``), and every cache file of the kernel in
it must be a regular file of ours that nobody else may write. Otherwise caching is off for that
kernel in this run, with one warning naming the file or folder and its mode; a refused cache
file is removed (it is never loaded), so that the next run writes a private one.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import stat
import sys
import tempfile
import types
import uuid
import warnings
from pathlib import Path
from typing import Callable

ENV = "GPFL_DRAKE_KERNEL_CACHE"


class _Unusable(Exception):
    """The cache folder cannot be trusted or written."""


class _UnsafeEntries(_Unusable):
    """Cache files (in a folder that is itself safe) that must not be loaded: ``entries``."""

    def __init__(self, message: str, entries: list[Path]):
        super().__init__(message)
        self.entries = entries


_WRITABLE_BY_OTHERS = stat.S_IWGRP | stat.S_IWOTH


def _uid() -> int | None:
    return os.getuid() if hasattr(os, "getuid") else None


def cache_dir() -> Path | None:
    """The kernel cache folder, or None when caching is off."""
    return _location()[0]


def _location() -> tuple[Path | None, Path | None]:
    """``(cache folder or None, the top folder of the library's own default location or None)``."""
    value = os.environ.get(ENV)
    if value is not None and value.strip().lower() in ("off", "0", "none", ""):
        return None, None
    if value:
        return Path(value).expanduser(), None
    import numba

    top = Path.home() / ".cache" / "gpfl_drake"
    return top / "kernels" / f"numba-{numba.__version__}", top


def _make_private_dirs(folder: Path) -> None:
    """Create ``folder`` and the folders above it that are missing, each with mode 0700 whatever the umask."""
    missing = []
    for path in (folder, *folder.parents):
        if os.path.lexists(path):
            break
        missing.append(path)
    for path in reversed(missing):
        try:
            os.mkdir(path, 0o700)
        except FileExistsError:
            continue  # made meanwhile (by another process): checked like any existing folder
        os.chmod(path, 0o700)  # mkdir's mode is masked by the umask


def _mode(info: os.stat_result) -> str:
    return f"mode {stat.S_IMODE(info.st_mode):04o}"


def _own_private_folder(path: Path, tighten: bool, how: str) -> None:
    """Check the existing folder ``path``: ours, a folder, and writable by nobody else. One of the
    library's own (``tighten``) that others may write is made private; any other is refused, ``how``
    saying how to fix it."""
    info = os.stat(path)
    if not stat.S_ISDIR(info.st_mode):
        raise _Unusable(f"{path} is not a folder")
    uid = _uid()
    if uid is not None and info.st_uid != uid:
        raise _Unusable(f"{path} belongs to another user (uid {info.st_uid})")
    if info.st_mode & _WRITABLE_BY_OTHERS:
        if not tighten:
            raise _Unusable(f"{path} is writable by other users ({_mode(info)}); {how}")
        os.chmod(path, stat.S_IMODE(info.st_mode) & ~_WRITABLE_BY_OTHERS)  # chmod go-w


def _private_folder(folder: Path, top: Path | None) -> None:
    """Make ``folder`` and its ``__pycache__`` usable: created private where missing, the library's own
    folders (``__pycache__``; with ``top``, the default location from ``top`` down) made private,
    any other one checked (see :func:`_own_private_folder`)."""
    _make_private_dirs(folder)
    fix = f"make it private (chmod go-w {folder}) or set ${ENV} to a private folder"
    if top is not None:
        for path in reversed([folder, *folder.parents]):
            if path == top or top in path.parents:
                _own_private_folder(path, tighten=True, how=fix)
    else:
        _own_private_folder(folder, tighten=False, how=fix)
    pycache = folder / "__pycache__"
    if not os.path.lexists(pycache):
        try:
            os.mkdir(pycache, 0o700)  # before numba makes it with the umask's mode
            os.chmod(pycache, 0o700)
        except FileExistsError:
            pass
    if pycache.is_dir() and not pycache.is_symlink():  # otherwise numba caches elsewhere, or the check refuses it
        _own_private_folder(pycache, tighten=True, how=fix)


def _numba_folder(path: Path) -> Path | None:
    """The folder under ``$NUMBA_CACHE_DIR`` where numba will cache the kernels of the file ``path``,
    or None when numba caches beside the file (or its internals are not the ones known here)."""
    from numba.core import caching, config

    if not config.CACHE_DIR:
        return None
    subpath = getattr(getattr(caching, "_CacheLocator", None), "get_suitable_cache_subpath", None)
    return Path(config.CACHE_DIR) / subpath(str(path)) if subpath is not None else None


def _check_cache_path(path: Path, stem: str) -> None:
    """Raise :class:`_Unusable` unless numba's cache folder ``path`` is safe to load pickles from
    (:class:`_UnsafeEntries` when the folder is, but cache files of ``stem`` in it are not)."""
    uid = _uid()
    path = Path(os.path.abspath(path))
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        return  # nothing to load yet; numba creates it when it saves
    if not stat.S_ISDIR(info.st_mode):
        raise _Unusable(f"numba's cache folder {path} is not a folder")
    if uid is not None and info.st_uid != uid:
        raise _Unusable(f"numba's cache folder {path} belongs to another user (uid {info.st_uid})")
    if info.st_mode & _WRITABLE_BY_OTHERS:
        raise _Unusable(f"numba's cache folder {path} is writable by other users ({_mode(info)}); "
                        f"make it private (chmod go-w {path})")
    for parent in path.parents:
        pinfo = os.stat(parent)
        if uid is not None and pinfo.st_uid not in (uid, 0):
            raise _Unusable(f"{parent}, above numba's cache folder {path}, belongs to another user (uid {pinfo.st_uid})")
        if pinfo.st_mode & _WRITABLE_BY_OTHERS and not pinfo.st_mode & stat.S_ISVTX:
            raise _Unusable(f"{parent}, above numba's cache folder {path}, is writable by other users ({_mode(pinfo)}); "
                            f"make it private (chmod go-w {parent}) or set ${ENV} to a folder under private ones")
    problems, bad = [], []
    for entry in sorted(path.glob(f"{stem}.*")):
        einfo = os.lstat(entry)
        if uid is not None and einfo.st_uid != uid:
            problems.append(f"cache file {entry} belongs to another user (uid {einfo.st_uid})")
        elif not stat.S_ISREG(einfo.st_mode):
            problems.append(f"cache file {entry} is not a regular file")
        elif einfo.st_mode & _WRITABLE_BY_OTHERS:
            problems.append(f"cache file {entry} is writable by other users ({_mode(einfo)})")
        else:
            continue
        bad.append(entry)
    if bad:
        raise _UnsafeEntries("; ".join(problems) + "; not loaded, and removed", bad)


def _private_cache_files(module) -> None:
    """Have numba write the cache files of ``module``'s dispatchers with mode 0600 whatever the umask
    (each dispatcher's index/data file writer, which numba otherwise opens with the umask's mode)."""
    for value in vars(module).values():
        cache_file = getattr(getattr(value, "_cache", None), "_cache_file", None)
        if cache_file is not None and hasattr(cache_file, "_open_for_write"):
            cache_file._open_for_write = _open_private_for_write


@contextlib.contextmanager
def _open_private_for_write(filepath):
    """numba's ``IndexDataCacheFile._open_for_write`` (a temporary file renamed over ``filepath``), the file private."""
    tmpname = f"{filepath}.tmp.{uuid.uuid4().hex[:16]}"
    fd = os.open(tmpname, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o600)
    try:
        if hasattr(os, "fchmod"):
            os.fchmod(fd, 0o600)  # os.open's mode is masked by the umask
        else:
            os.chmod(tmpname, 0o600)
        with os.fdopen(fd, "wb") as f:
            yield f
        os.replace(tmpname, filepath)
    except BaseException:
        try:
            os.unlink(tmpname)
        except OSError:
            pass
        raise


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
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")  # mode 0600
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _is_private_copy(path: Path, text: bytes) -> bool:
    """Whether ``path`` is a regular file of ours that nobody else may write, holding ``text``."""
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        return False
    uid = _uid()
    if not stat.S_ISREG(info.st_mode) or (uid is not None and info.st_uid != uid) or info.st_mode & _WRITABLE_BY_OTHERS:
        return False
    return info.st_size == len(text) and path.read_bytes() == text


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
        folder, top = _location()
        if folder is not None:
            _private_folder(folder, top)
            path = folder / f"{name}_{digest}.py"
            if not _is_private_copy(path, source.encode()):
                _write_atomically(path, source.encode())  # another file, or one others may write, is replaced
            numba_folder = _numba_folder(path)
            if numba_folder is not None and not os.path.lexists(numba_folder):
                _make_private_dirs(numba_folder)  # before numba makes it with the umask's mode
            module = _run(source, module_name, str(path), cache=True)
            _private_cache_files(module)
            where = _cache_paths(module)  # where numba will read its pickles from
            try:
                for folder_ in where:
                    _check_cache_path(folder_, path.stem)
            except _UnsafeEntries as exc:
                for entry in exc.entries:
                    entry.unlink(missing_ok=True)
                raise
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
