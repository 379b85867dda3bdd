"""Tests of gpfl_drake.plotting on made-up results: each figure is a PNG of the size its layout
asks for (one panel per joint, four panels a row)."""

import matplotlib.image
import numpy as np
import pytest

from gpfl_drake.plotting import error_boxplot, plot_tracking
from helpers import N, made_up_result

DPI = 110  # plotting's resolution


@pytest.mark.parametrize("quantity", ["q", "tau", "error"])
def test_plot_tracking_draws_one_panel_per_joint(quantity, tmp_path):
    runs = [made_up_result("exact FL", error=0.001), made_up_result("GP-FL", "gip", error=0.01, torque=-3.0)]
    path = plot_tracking(runs, tmp_path / "sub" / f"{quantity}.png", quantity, title="made up")
    assert path == tmp_path / "sub" / f"{quantity}.png"
    rows, cols = int(np.ceil(N / 4)), min(N, 4)
    height, width, _ = matplotlib.image.imread(path).shape
    assert (width, height) == (round(4 * cols * DPI), round(2.8 * rows * DPI))


def test_error_boxplot_draws_every_joint_of_every_model(tmp_path):
    rng = np.random.default_rng(0)
    errors = {"SE": np.abs(rng.normal(size=(40, N))), "GIP": np.abs(rng.normal(size=(40, N))) / 10}
    path = error_boxplot(errors, tmp_path / "box.png")
    height, width, _ = matplotlib.image.imread(path).shape
    assert (width, height) == (10 * DPI, 4 * DPI)


def test_the_library_sets_no_backend_and_leaves_pyplot_alone():
    """Importing every module that draws selects no matplotlib backend and imports no pyplot, so a
    user's notebook keeps its own; the figures still save (through Figure's own canvas)."""
    import subprocess
    import sys

    code = ("import sys, matplotlib\n"
            "import gpfl_drake.plotting, gpfl_drake.paper.report, gpfl_drake.mismatch.report, gpfl_drake.sweep.summary\n"
            "print('matplotlib.pyplot' in sys.modules, matplotlib.rcParams._get('backend') is matplotlib.rcsetup._auto_backend_sentinel)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "True"]
