"""Tests of gpfl_drake.sweep.scenarios: the model-mismatch seam."""

import pytest

from gpfl_drake.mismatch.options import default_robot, held_out_robot
from gpfl_drake.sweep.scenarios import MISMATCH_SCENARIOS, true_robot
from gpfl_drake.sweep.spec import AXES


def test_no_mismatch_simulates_the_nominal_robot():
    assert true_robot("none") is None  # run_tracking's default: the nominal iiwa


def test_the_mismatch_scenarios_are_the_studys_robots():
    assert true_robot("default") == default_robot() and true_robot("held_out") == held_out_robot()
    assert true_robot("held_out").payload.mass == 8.0 and true_robot("default").payload.mass == 5.0


def test_an_unknown_scenario_is_refused_by_name():
    with pytest.raises(ValueError, match="unknown mismatch scenario 'payload'"):
        true_robot("payload")


def test_the_spec_accepts_exactly_the_listed_scenarios():
    check, default = AXES["mismatch"]
    assert default == ("none",) and all(check(name, "mismatch") == name for name in MISMATCH_SCENARIOS)
