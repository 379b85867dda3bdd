"""The true robot in Drake: its plants, its friction and sensor systems, its fingerprint, and the
models a user would reach for (the Drake edge of :mod:`gpfl_drake.mismatch`).

- :class:`TrueWorld` is the true robot as a world factory (:mod:`gpfl_drake.world`): the iiwa
  with the payload welded to its last link, its links' masses scaled (the URDF edited before
  parsing), :class:`JointFrictionSystem` feeding the plant's ``applied_generalized_force`` input,
  and :class:`MeasuredState` adding the sensor noise to the state that the controller sees.
  :func:`gpfl_drake.collection.collect_dataset` and :func:`gpfl_drake.experiments.run_tracking`
  take it as ``world=``.
- :func:`nominal_model` is the URDF's exact inverse dynamics (what a user has: wrong);
  :func:`oracle_model` the true robot's (its payload and scaled links) plus the friction
  added analytically (an upper bound a user never has).
- :func:`true_fingerprint` tells robots apart: the rigid-body fingerprint of
  :func:`~gpfl_drake.plant.plant_fingerprint`, combined with the friction when there is any
  (MultibodyPlant does not see a friction system). A robot with nothing added has the nominal
  plant's fingerprint.
"""

from __future__ import annotations

import hashlib
import json
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import RotationalInertia, SpatialInertia
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from gpfl_drake.mismatch.friction import JointFrictionModel
from gpfl_drake.mismatch.options import JointFriction, TrueRobot
from gpfl_drake.plant import (
    IIWA14_URDF,
    ExactInverseDynamics,
    PlantOptions,
    add_iiwa,
    joint_names,
    make_controller_plant,
    plant_fingerprint,
)
from gpfl_drake.residual import ResidualInverseDynamics
from gpfl_drake.world import World

_DRAKE_NS = "http://drake.mit.edu"


def scaled_model_text(link_mass_scale, model_file: Path | None = None) -> str | None:
    """The URDF with each named link's ``<mass>`` and ``<inertia>`` multiplied by its factor
    (centre of mass kept), as a string; None when there is nothing to scale. An unknown link is
    refused, naming the links that have an inertia."""
    scales = dict(link_mass_scale)
    if not scales:
        return None
    ET.register_namespace("drake", _DRAKE_NS)
    root = ET.parse(model_file or IIWA14_URDF).getroot()
    links = {link.get("name"): link for link in root.iter("link") if link.find("inertial") is not None}
    unknown = sorted(set(scales) - set(links))
    if unknown:
        raise ValueError(f"TrueRobot.link_mass_scale names {unknown}, which are not links with an inertia in the model; "
                         f"its links are {sorted(links)}")
    for name, factor in scales.items():
        inertial = links[name].find("inertial")
        mass = inertial.find("mass")
        mass.set("value", repr(float(mass.get("value")) * factor))
        inertia = inertial.find("inertia")
        for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
            inertia.set(key, repr(float(inertia.get(key, "0")) * factor))
    return ET.tostring(root, encoding="unicode")


def _payload_welder(robot: TrueRobot):
    """``before_finalize(plant, instance)`` that welds ``robot.payload`` to its link (None: no payload)."""
    payload = robot.payload
    if payload.mass == 0:
        return None

    def weld(plant: MultibodyPlant, instance) -> None:
        if not plant.HasBodyNamed(payload.link, instance):
            raise ValueError(f"Payload.link {payload.link!r} is not a body of the robot model")
        Ixx, Iyy, Izz, Ixy, Ixz, Iyz = payload.inertia
        inertia = SpatialInertia.MakeFromCentralInertia(payload.mass, np.array(payload.com),
                                                        RotationalInertia(Ixx, Iyy, Izz, Ixy, Ixz, Iyz))
        body = plant.AddRigidBody("payload", instance, inertia)
        plant.WeldFrames(plant.GetBodyByName(payload.link, instance).body_frame(), body.body_frame(), RigidTransform())

    return weld


def _plant_arguments(robot: TrueRobot) -> dict:
    if not isinstance(robot, TrueRobot):
        raise TypeError(f"robot must be a gpfl_drake.mismatch.TrueRobot, got {robot!r}")
    return {"model_text": scaled_model_text(robot.link_mass_scale), "before_finalize": _payload_welder(robot)}


def make_true_controller_plant(robot: TrueRobot, options: PlantOptions = PlantOptions()) -> MultibodyPlant:
    """A continuous, finalized plant of the true robot's rigid-body dynamics (payload, scaled links;
    friction is not a plant element: see :func:`oracle_model`)."""
    plant = make_controller_plant(options, **_plant_arguments(robot))
    robot.friction.vectors(plant.num_velocities())  # friction given for another number of joints is refused here
    return plant


def true_fingerprint(robot: TrueRobot, plant: MultibodyPlant) -> str:
    """The fingerprint of the true robot whose rigid-body plant is ``plant``: ``plant_fingerprint(plant)``
    alone without friction, else a SHA-256 of it together with the friction's values (9 digits)."""
    rigid = plant_fingerprint(plant)
    if robot.friction.is_zero:
        return rigid
    Fc, Fv = robot.friction.vectors(plant.num_velocities())
    digits = lambda x: [float(f"{v:.9g}") for v in np.atleast_1d(x)]  # noqa: E731
    blob = json.dumps({"rigid_body": rigid, "coulomb": digits(Fc), "viscous": digits(Fv), "width": digits(robot.friction.width)})
    return hashlib.sha256(blob.encode()).hexdigest()


class JointFrictionSystem(LeafSystem):
    """The joint friction as a Drake system: ``generalized_force = −τ_f(q̇)``, ``τ_f = F_c ∘ tanh(q̇/ε) + F_v ∘ q̇``.

    Input ``state`` [q, q̇] (the plant's true state), output ``generalized_force`` [n], for the
    plant's ``applied_generalized_force`` input. Direct feedthrough; no state.
    """

    def __init__(self, friction: JointFriction, num_joints: int, name: str = "joint friction"):
        super().__init__()
        if not isinstance(friction, JointFriction):
            raise TypeError(f"friction must be a JointFriction, got {friction!r}")
        self._friction = friction
        self._n = num_joints
        friction.vectors(num_joints)  # the size is checked now
        self.set_name(name)
        self._x = self.DeclareVectorInputPort("state", 2 * num_joints)
        self.DeclareVectorOutputPort("generalized_force", num_joints, self._CalcForce)

    @property
    def friction(self) -> JointFriction:
        return self._friction

    def _CalcForce(self, context, output):
        output.SetFromVector(-self._friction.torque(self._x.Eval(context)[self._n :]))


class MeasuredState(LeafSystem):
    """The state a sensor reports: ``measured_state = state + w_k``, ``w_k`` the ``k``-th row of a
    fixed noise table, ``k = round(t / dt)`` (the last row beyond the table's end).

    The table is drawn once, when the system is made (:meth:`SensorNoise.state_noise`), so a run is
    the same for the same seed. Direct feedthrough; no state.
    """

    def __init__(self, noise: np.ndarray, time_step: float, name: str = "measured state"):
        super().__init__()
        noise = np.array(noise, dtype=float)
        if noise.ndim != 2 or noise.shape[0] < 1 or not np.all(np.isfinite(noise)):
            raise ValueError(f"noise must be a finite table [steps, 2n], got shape {noise.shape}")
        noise.flags.writeable = False
        self._noise, self._dt = noise, float(time_step)
        self.set_name(name)
        self._x = self.DeclareVectorInputPort("state", noise.shape[1])
        self.DeclareVectorOutputPort("measured_state", noise.shape[1], self._CalcMeasured)

    def _CalcMeasured(self, context, output):
        k = min(int(round(context.get_time() / self._dt)), self._noise.shape[0] - 1)
        output.SetFromVector(self._x.Eval(context) + self._noise[k])


@dataclass(frozen=True)
class TrueWorld:
    """The true robot as a world factory (:mod:`gpfl_drake.world`): the plant as
    :func:`~gpfl_drake.plant.add_iiwa` with the payload and scaled links, its friction (when there
    is any) feeding the plant's ``applied_generalized_force`` input, and its noisy state (when there
    is noise: drawn for ``duration`` seconds of run ``run_seed``) as the ``measured_state``.

    The world's fingerprint is the robot's :func:`true_fingerprint`; its torque noise the robot's
    torque sensor; its description (what a data set records) the robot's options and the nominal
    plant's fingerprint.
    """

    robot: TrueRobot

    def __post_init__(self):
        _plant_arguments(self.robot)  # a TrueRobot, or a TypeError naming what was given

    def __call__(self, builder: DiagramBuilder, options: PlantOptions = PlantOptions(), run_seed: int = 0,
                 duration: float = 0.0) -> World:
        robot = self.robot
        plant, scene_graph, instance = add_iiwa(builder, options, **_plant_arguments(robot))
        n = plant.num_velocities()
        state = plant.get_state_output_port()
        if not robot.friction.is_zero:
            friction = builder.AddSystem(JointFrictionSystem(robot.friction, n))
            builder.Connect(state, friction.GetInputPort("state"))
            builder.Connect(friction.GetOutputPort("generalized_force"), plant.get_applied_generalized_force_input_port())
        else:
            robot.friction.vectors(n)
        measured = state
        if robot.noise.on_state:
            steps = int(np.ceil(duration / options.time_step)) + 2
            sensor = builder.AddSystem(MeasuredState(robot.noise.state_noise(run_seed, steps, n), options.time_step))
            builder.Connect(state, sensor.GetInputPort("state"))
            measured = sensor.GetOutputPort("measured_state")
        description = {"robot": robot.to_dict(), "nominal_fingerprint": plant_fingerprint(make_controller_plant(options))}
        return World(plant, scene_graph, instance, measured, plant.get_actuation_input_port(), true_fingerprint(robot, plant),
                     torque_noise=robot.noise.torque_noise if robot.noise.torque_std > 0 else None, description=description)


def nominal_model(options: PlantOptions = PlantOptions()) -> ExactInverseDynamics:
    """The URDF's exact inverse dynamics: the model a user has, and the base of a residual model."""
    return ExactInverseDynamics(make_controller_plant(options))


def oracle_model(robot: TrueRobot, options: PlantOptions = PlantOptions()):
    """The true robot's exact model: its rigid-body dynamics (payload, scaled links) plus its
    friction added analytically; fingerprint :func:`true_fingerprint`."""
    rigid = ExactInverseDynamics(make_true_controller_plant(robot, options))
    if robot.friction.is_zero:
        return rigid
    fingerprint = true_fingerprint(robot, rigid.plant)
    friction = JointFrictionModel(robot.friction, joint_names(rigid.plant), fingerprint, rigid.fingerprint)
    return ResidualInverseDynamics(rigid, friction, fingerprint=fingerprint)
