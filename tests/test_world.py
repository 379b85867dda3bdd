"""Tests of gpfl_drake.world: the world seam that data collection and tracking build around."""

import dataclasses

import numpy as np
import pytest
from helpers import N
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Gain

from gpfl_drake.app.controllers import exact_model_controller
from gpfl_drake.collection import CollectionConfig, collect_dataset
from gpfl_drake.experiments import TrackingConfig, run_tracking
from gpfl_drake.plant import make_controller_plant, plant_fingerprint
from gpfl_drake.world import NominalWorld, World, check_world


@dataclasses.dataclass(frozen=True)
class ScaledActuator:
    """A user's world: the nominal robot behind an actuator of gain ``k`` (torque ``k τ`` reaches the plant)."""

    k: float

    def __call__(self, builder, options, run_seed=0, duration=0.0) -> World:
        world = NominalWorld()(builder, options, run_seed, duration)
        gain = builder.AddSystem(Gain(self.k, N))
        builder.Connect(gain.get_output_port(), world.actuation)
        return dataclasses.replace(world, actuation=gain.get_input_port(), fingerprint=f"scaled {self.k}",
                                   description={"actuator_gain": self.k})


def test_the_nominal_world_is_the_model_file_robot():
    builder = DiagramBuilder()
    world = NominalWorld()(builder)
    assert world.plant.time_step() == 1e-3 and world.plant.num_positions() == N
    assert world.fingerprint == plant_fingerprint(make_controller_plant())
    assert world.measured_state is world.true_state and world.actuation is world.plant.get_actuation_input_port()
    assert world.torque_noise is None and dict(world.description) == {}


def test_tracking_drives_the_worlds_actuation_port():
    """Through a unit-gain actuator the run is the nominal one bit for bit; through a gain of 0.2 a fifth
    of the exact FL torque reaches the arm, which the controller does not know of: the arm sags away
    from a reference it otherwise follows to round-off."""
    config = TrackingConfig(duration=0.05)
    nominal = run_tracking(exact_model_controller(config), config)
    same = run_tracking(exact_model_controller(config), config, world=ScaledActuator(1.0))
    assert np.array_equal(same.q, nominal.q) and np.array_equal(same.tau, nominal.tau)
    weak = run_tracking(exact_model_controller(config), config, world=ScaledActuator(0.2))
    assert np.abs(weak.error).max() > 5 * np.abs(nominal.error).max()


def test_collection_records_the_worlds_fingerprint_and_description():
    config = CollectionConfig(duration=0.2, seed=3)
    data = collect_dataset(config, progress=False, world=ScaledActuator(1.0))
    plain = collect_dataset(config, progress=False)
    assert np.array_equal(data.tau, plain.tau) and np.array_equal(data.q, plain.q)
    assert data.plant_fingerprint == "scaled 1.0" and data.meta["actuator_gain"] == 1.0
    assert plain.plant_fingerprint == plant_fingerprint(make_controller_plant())
    assert data.joint_types == plain.joint_types == ("revolute",) * N


def test_a_world_that_is_not_a_factory_is_refused_by_name():
    with pytest.raises(TypeError, match="world must be a world factory"):
        check_world("iiwa14")
    with pytest.raises(TypeError, match="world must be a world factory"):
        run_tracking(exact_model_controller(TrackingConfig(duration=0.01)), TrackingConfig(duration=0.01), world="iiwa14")
