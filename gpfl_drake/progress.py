"""Progress bars for long work (tqdm): shown on a terminal, quiet otherwise or when asked.

Every long-running function of the library (data collection, hyperparameter search, the study's
runs) takes ``progress``: ``None`` (the default) shows a bar only when standard error is a
terminal, ``True`` always shows one, ``False`` never does. Bars go to standard error, so that
tables printed on standard output stay clean.
"""

from __future__ import annotations

import sys

from tqdm.auto import tqdm


def enabled(progress: bool | None) -> bool:
    """Whether to show a bar: ``progress`` if given, else whether stderr is a terminal."""
    if progress is None:
        stream = sys.stderr
        return bool(getattr(stream, "isatty", lambda: False)())
    if not isinstance(progress, bool):
        raise TypeError(f"progress must be True, False or None (a bar on a terminal only), got {progress!r}")
    return progress


def bar(total: float | None, desc: str, progress: bool | None = None, unit: str = "it", **kwargs) -> tqdm:
    """A tqdm bar over ``total`` units, disabled unless :func:`enabled` says so."""
    return tqdm(total=total, desc=desc, unit=unit, disable=not enabled(progress), file=sys.stderr, dynamic_ncols=True,
                leave=False, **kwargs)


def advance(simulator, duration: float, desc: str, progress: bool | None = None, steps: int = 50) -> None:
    """``simulator.AdvanceTo(duration)`` in up to ``steps`` pieces, with a bar over simulated time.

    The pieces do not change the simulation: a discrete system's updates fall on its own period
    whatever the stops in between.
    """
    steps = max(1, int(steps))
    with bar(duration, desc, progress, unit="s", bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} s simulated [{elapsed}<{remaining}]") as shown:
        for k in range(1, steps + 1):
            t = duration if k == steps else duration * k / steps  # the last stop exactly at duration
            simulator.AdvanceTo(t)
            shown.update(t - shown.n)
