"""Tests of gpfl_drake.paper.numbers: the paper's tables cover what the study runs, one entry per joint."""

from gpfl_drake.gp_model import KERNELS
from gpfl_drake.paper.numbers import PAPER_NMSE, PAPER_TRACKING
from gpfl_drake.app.controllers import EXPERIMENTS, GP_CONTROLLERS
from helpers import N


def test_paper_nmse_has_one_value_per_joint_for_each_kernel():
    assert set(PAPER_NMSE) == set(KERNELS)
    for kernel, values in PAPER_NMSE.items():
        assert len(values) == N and all(v > 0 for v in values), kernel
    # the paper's finding: GIP is more accurate than SE on every joint
    assert all(gip < se for gip, se in zip(PAPER_NMSE["gip"], PAPER_NMSE["se"]))


def test_paper_tracking_findings_cover_every_gp_run_of_the_study():
    """One finding per (experiment, FL controller, kernel); FF-PD is not in the paper's study."""
    expected = {(e, c, k) for e in EXPERIMENTS for c in GP_CONTROLLERS if c != "FF-PD" for k in KERNELS}
    assert set(PAPER_TRACKING) == expected
    assert all(isinstance(text, str) and text for text in PAPER_TRACKING.values())
