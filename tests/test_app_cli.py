"""Tests of gpfl_drake.app.cli: the library's status lines reach a program only through logging."""

import io
import logging

from gpfl_drake.app.cli import LOGGER, configure_logging


def test_status_lines_are_shown_at_info_and_hidden_when_quiet():
    status = logging.getLogger("gpfl_drake.app.learning")
    shown, hidden = io.StringIO(), io.StringIO()
    configure_logging(stream=shown)
    status.info("training the GIP model")
    configure_logging(quiet=True, stream=hidden)  # replaces the handler, does not add a second
    status.info("training the SE model")
    status.warning("cached model unusable")
    assert shown.getvalue() == "training the GIP model\n"
    assert hidden.getvalue() == "cached model unusable\n"
    assert sum(getattr(h, "_gpfl_drake_cli", False) for h in logging.getLogger(LOGGER).handlers) == 1
