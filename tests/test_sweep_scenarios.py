"""Tests of gpfl_drake.sweep.scenarios: the model-mismatch seam."""

import pytest

from gpfl_drake.mismatch.options import default_robot, held_out_robot
from gpfl_drake.mismatch.world import TrueWorld
from gpfl_drake.sweep.scenarios import MISMATCH_SCENARIOS, scenario_world
from gpfl_drake.sweep.spec import AXES
from gpfl_drake.world import NominalWorld


def test_no_mismatch_simulates_the_nominal_robot():
    assert scenario_world("none") == NominalWorld()  # run_tracking's default


def test_the_mismatch_scenarios_are_the_studys_robots():
    assert scenario_world("default") == TrueWorld(default_robot()) and scenario_world("held_out") == TrueWorld(held_out_robot())
    assert scenario_world("held_out").robot.payload.mass == 8.0 and scenario_world("default").robot.payload.mass == 5.0


def test_an_unknown_scenario_is_refused_by_name():
    with pytest.raises(ValueError, match="unknown mismatch scenario 'payload'"):
        scenario_world("payload")


def test_the_spec_accepts_exactly_the_listed_scenarios():
    check, default = AXES["mismatch"]
    assert default == ("none",) and all(check(name, "mismatch") == name for name in MISMATCH_SCENARIOS)
