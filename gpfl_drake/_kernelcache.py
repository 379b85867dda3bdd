"""Generated numba kernels as real files, so that numba's ``cache=True`` keeps their machine code
between processes (compiling the control-loop passes takes 10-20 s per kernel on a slow machine).

:func:`load` writes the generated source to ``<cache>/<name>_<sha256 of source>.py`` (atomically,
if absent), checks that the file holds exactly that source, and imports it; numba stores the
compiled code in ``__pycache__`` beside it and reuses it while the file and numba are unchanged.
The cache folder is ``$GPFL_DRAKE_KERNEL_CACHE`` if set, else ``~/.cache/gpfl_drake/kernels``;
``GPFL_DRAKE_KERNEL_CACHE=off`` compiles in memory every time. A folder that cannot be written is
reported once and the kernels are compiled in memory. Only source this library generated is
ever imported: a file whose content differs from the generated text is replaced, never run.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
import tempfile
import warnings
from pathlib import Path

ENV = "GPFL_DRAKE_KERNEL_CACHE"


def cache_dir() -> Path | None:
    """The kernel cache folder, or None when caching is off."""
    value = os.environ.get(ENV)
    if value is not None and value.strip().lower() in ("off", "0", "none", ""):
        return None
    if value:
        return Path(value).expanduser()
    import numba

    return Path.home() / ".cache" / "gpfl_drake" / "kernels" / f"numba-{numba.__version__}"


def _write_atomically(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load(name: str, source: str):
    """Import the generated ``source`` as a module (from the file cache when it is usable)."""
    digest = hashlib.sha256(source.encode()).hexdigest()[:16]
    folder = cache_dir()
    if folder is not None:
        path = folder / f"{name}_{digest}.py"
        try:
            folder.mkdir(parents=True, exist_ok=True)
            if not (path.is_file() and path.read_text(encoding="utf-8") == source):
                _write_atomically(path, source)
            if path.read_text(encoding="utf-8") == source:
                return _import(f"gpfl_drake._kernels.{name}_{digest}", path, cache=True)
        except OSError as exc:
            warnings.warn(f"gpfl_drake: kernel cache {folder} not usable ({exc}); compiling in memory "
                          f"(set {ENV}=off to silence this)", RuntimeWarning, stacklevel=3)
    # In memory: the same text, with numba's cache off (there is no file for it to key on).
    module = type(sys)(f"gpfl_drake._kernels.{name}_{digest}")
    module.__dict__["CACHE"] = False
    exec(compile(source, f"<gpfl_drake kernel {name}>", "exec"), module.__dict__)  # our own generated text
    return module


def _import(module_name: str, path: Path, cache: bool):
    spec = importlib.util.spec_from_file_location(module_name, path)
    module = importlib.util.module_from_spec(spec)
    module.__dict__["CACHE"] = cache
    sys.modules[module_name] = module  # numba's cache locates functions through their module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        sys.modules.pop(module_name, None)
        raise
    return module
