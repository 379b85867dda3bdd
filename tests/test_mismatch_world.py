"""Tests of gpfl_drake.mismatch.world: the friction system against its closed form and wired into the
plant, the payload's gravity torque through Drake's Jacobian, scaled links, the noisy state, the
fingerprint that refuses a model of another robot, and the nominal and oracle models."""

import dataclasses

import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import DiagramBuilder

from gpfl_drake.dynamics import IncompatibleModelError
from gpfl_drake.mismatch.options import GRAVITY, JointFriction, Payload, SensorNoise, TrueRobot, default_robot
from gpfl_drake.mismatch.world import (
    JointFrictionSystem,
    MeasuredState,
    TrueWorld,
    make_true_controller_plant,
    nominal_model,
    oracle_model,
    scaled_model_text,
    true_fingerprint,
)
from gpfl_drake.plant import NOMINAL_Q0, ExactInverseDynamics, PlantOptions, plant_fingerprint
from gpfl_drake.systems import ModelBasedController
from helpers import N, random_inputs

FRICTION = JointFriction(coulomb=np.linspace(0.5, 3.0, N), viscous=np.linspace(0.05, 0.4, N), width=0.02)


def test_friction_system_output_is_the_closed_form(rng):
    system = JointFrictionSystem(FRICTION, N)
    context = system.CreateDefaultContext()
    q, v = rng.normal(size=N), rng.normal(0.0, 0.05, N)
    system.GetInputPort("state").FixValue(context, np.concatenate([q, v]))
    out = system.GetOutputPort("generalized_force").Eval(context)
    expected = -(np.array(FRICTION.coulomb) * np.tanh(v / 0.02) + np.array(FRICTION.viscous) * v)
    assert np.allclose(out, expected, rtol=1e-14, atol=0)
    with pytest.raises(ValueError, match="given for 7 joints, the robot has 3"):
        JointFrictionSystem(FRICTION, 3)


def test_friction_reaches_the_plant_and_the_noise_reaches_only_the_controller(rng):
    robot = TrueRobot(friction=FRICTION, noise=SensorNoise(position_std=1e-3, velocity_std=1e-2, seed=3))
    builder = DiagramBuilder()
    world = TrueWorld(robot)(builder, run_seed=5, duration=0.01)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = world.plant.GetMyMutableContextFromRoot(context)
    q, v = NOMINAL_Q0 + rng.normal(0, 0.1, N), rng.normal(0.0, 0.05, N)
    world.plant.SetPositions(plant_context, q)
    world.plant.SetVelocities(plant_context, v)
    applied = world.plant.get_applied_generalized_force_input_port().Eval(plant_context)
    assert np.allclose(applied, -FRICTION.torque(v), rtol=1e-14, atol=0)  # the true velocity, not the measured one
    port = world.measured_state
    measured = port.Eval(port.get_system().GetMyContextFromRoot(context))
    assert np.array_equal(measured, np.concatenate([q, v]) + robot.noise.state_noise(5, 12, N)[0])


def test_measured_state_reads_its_table_by_step():
    table = np.arange(12.0).reshape(3, 4)
    system = MeasuredState(table, 0.01)
    context = system.CreateDefaultContext()
    system.GetInputPort("state").FixValue(context, np.ones(4))
    for t, row in ((0.0, 0), (0.0099999, 1), (0.02, 2), (5.0, 2)):
        context.SetTime(t)
        assert np.array_equal(system.GetOutputPort("measured_state").Eval(context), 1.0 + table[row])


def test_payload_adds_m_g_through_the_jacobian_of_its_centre_of_mass(rng):
    payload = Payload.solid_cylinder(4.0, 0.04, 0.2, com=(0.02, -0.01, 0.1))
    plain = make_true_controller_plant(TrueRobot())
    loaded = make_true_controller_plant(TrueRobot(payload=payload))
    for _ in range(3):
        q = rng.uniform(-1.5, 1.5, N)
        c0, c1 = plain.CreateDefaultContext(), loaded.CreateDefaultContext()
        plain.SetPositions(c0, q)
        loaded.SetPositions(c1, q)
        frame = loaded.GetBodyByName("payload").body_frame()
        J = loaded.CalcJacobianTranslationalVelocity(c1, JacobianWrtVariable.kV, frame, np.array(payload.com),
                                                     loaded.world_frame(), loaded.world_frame())  # [3, n]
        expected = J.T @ np.array([0.0, 0.0, -payload.mass * GRAVITY])  # τ_g: generalized force of the payload's weight
        diff = loaded.CalcGravityGeneralizedForces(c1) - plain.CalcGravityGeneralizedForces(c0)
        assert np.allclose(diff, expected, rtol=1e-12, atol=1e-10)
        # and the lever arm of joint 1 (vertical axis) is zero: the weight has no moment about it
        assert abs(diff[0]) < 1e-10


def test_scaled_links_scale_mass_and_inertia_and_keep_the_centre_of_mass():
    robot = TrueRobot(link_mass_scale={"iiwa_link_3": 1.2, "iiwa_link_6": 0.8})
    nominal, scaled = make_true_controller_plant(TrueRobot()), make_true_controller_plant(robot)
    for name, factor in (("iiwa_link_3", 1.2), ("iiwa_link_6", 0.8), ("iiwa_link_2", 1.0)):
        a, b = nominal.GetBodyByName(name).default_spatial_inertia(), scaled.GetBodyByName(name).default_spatial_inertia()
        assert b.get_mass() == pytest.approx(factor * a.get_mass(), rel=1e-15)
        assert np.allclose(b.get_com(), a.get_com(), rtol=0, atol=0)
        assert np.allclose(b.CalcRotationalInertia().CopyToFullMatrix3(), factor * a.CalcRotationalInertia().CopyToFullMatrix3(), rtol=1e-14)
    with pytest.raises(ValueError, match="'iiwa_link_9'.*its links are"):
        scaled_model_text({"iiwa_link_9": 1.1})
    assert scaled_model_text({}) is None


def test_a_robot_with_nothing_added_is_the_nominal_robot(controller_plant):
    assert true_fingerprint(TrueRobot(), make_true_controller_plant(TrueRobot())) == plant_fingerprint(controller_plant)
    assert isinstance(oracle_model(TrueRobot()), ExactInverseDynamics)


def test_fingerprint_tells_each_change_apart(controller_plant):
    prints = {plant_fingerprint(controller_plant)}
    for robot in (TrueRobot(payload=Payload(mass=1.0)), TrueRobot(payload=Payload(mass=1.1)), TrueRobot(friction=FRICTION),
                  TrueRobot(friction=dataclasses.replace(FRICTION, width=0.03)), TrueRobot(link_mass_scale={"iiwa_link_4": 1.1})):
        prints.add(true_fingerprint(robot, make_true_controller_plant(robot)))
    assert len(prints) == 6
    noisy = TrueRobot(noise=SensorNoise(torque_std=1.0))  # sensors do not change the dynamics
    assert true_fingerprint(noisy, make_true_controller_plant(noisy)) == plant_fingerprint(controller_plant)


def test_oracle_is_the_true_rigid_body_model_plus_the_friction(rng):
    robot = dataclasses.replace(default_robot(), friction=FRICTION)
    oracle = oracle_model(robot)
    rigid = ExactInverseDynamics(make_true_controller_plant(robot))
    q, v, _, _, a = random_inputs(rigid.plant, rng)
    assert np.allclose(oracle.inverse_dynamics(q, v, a), rigid.inverse_dynamics(q, v, a) + FRICTION.torque(v), rtol=1e-13, atol=1e-11)
    c, cr = oracle.components(q, v), rigid.components(q, v)
    assert np.array_equal(c.M, cr.M) and np.array_equal(c.g, cr.g)
    assert np.allclose(c.n, cr.n + FRICTION.torque(v), rtol=1e-13, atol=1e-11)
    step = oracle.evaluator()
    assert np.array_equal(step.inverse_dynamics(q, v, a), oracle.inverse_dynamics(q, v, a))


def test_a_model_of_the_true_robot_is_refused_by_another_robot_and_the_nominal_model_where_it_belongs():
    robot = default_robot()
    oracle, nominal = oracle_model(robot), nominal_model()
    other = oracle_model(dataclasses.replace(robot, payload=Payload(mass=1.0)))
    names = nominal.joint_names
    ModelBasedController(oracle, "fl", joint_names=names, plant_fingerprint=oracle.fingerprint)
    for wrong in (nominal.fingerprint, other.fingerprint):
        with pytest.raises(IncompatibleModelError, match="another robot or plant configuration"):
            ModelBasedController(oracle, "fl", joint_names=names, plant_fingerprint=wrong)
    ModelBasedController(nominal, "fl", joint_names=names, plant_fingerprint=plant_fingerprint(nominal.plant))
    with pytest.raises(IncompatibleModelError):
        ModelBasedController(nominal, "fl", joint_names=names, plant_fingerprint=oracle.fingerprint)
    with pytest.raises(IncompatibleModelError):  # another modelling option is another nominal robot
        ModelBasedController(nominal_model(PlantOptions(joint_damping=0.1)), "fl", plant_fingerprint=nominal.fingerprint)


def test_a_gp_trained_on_the_true_robot_carries_its_fingerprint_and_is_refused_elsewhere(single_thread_math):
    from gpfl_drake.collection import CollectionConfig, collect_dataset
    from helpers import train_tiny_model

    robot = default_robot()
    data = collect_dataset(CollectionConfig(duration=0.5, seed=1), progress=False, world=TrueWorld(robot))
    model = train_tiny_model(data)
    oracle, nominal = oracle_model(robot), nominal_model()
    assert model.fingerprint == data.plant_fingerprint == oracle.fingerprint
    assert data.meta["nominal_fingerprint"] == nominal.fingerprint
    ModelBasedController(model, "fl_dce", joint_names=nominal.joint_names, plant_fingerprint=oracle.fingerprint)
    for other in (nominal.fingerprint, oracle_model(dataclasses.replace(robot, friction=FRICTION)).fingerprint):
        with pytest.raises(IncompatibleModelError, match="another robot or plant configuration"):
            ModelBasedController(model, "fl_dce", joint_names=nominal.joint_names, plant_fingerprint=other)
