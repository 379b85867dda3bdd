"""What the command lines share: their status output.

The library reports status (collecting, training, cache misses) through :mod:`logging`, under the
``gpfl_drake`` logger, and never prints; a program decides what is shown. The example scripts call
:func:`configure_logging` once: status lines on standard error, so that tables on standard output
stay clean.
"""

from __future__ import annotations

import logging
import sys

#: The root logger of the library's status output.
LOGGER = "gpfl_drake"


def configure_logging(quiet: bool = False, stream=None) -> logging.Logger:
    """Show the library's status lines (INFO and above; WARNING and above when ``quiet``) on
    ``stream`` (default: standard error), as bare messages. Calling it again replaces the handler."""
    logger = logging.getLogger(LOGGER)
    for handler in list(logger.handlers):
        if getattr(handler, "_gpfl_drake_cli", False):
            logger.removeHandler(handler)
    handler = logging.StreamHandler(sys.stderr if stream is None else stream)
    handler.setFormatter(logging.Formatter("%(message)s"))
    handler._gpfl_drake_cli = True
    logger.addHandler(handler)
    logger.setLevel(logging.WARNING if quiet else logging.INFO)
    return logger
