"""Tracking experiments (paper Section V-B/C): build the diagram, simulate, return plain results."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from gpfl_drake.plant import NOMINAL_Q0, ExactInverseDynamics, PlantOptions, add_iiwa, joint_limits, joint_names, make_controller_plant
from gpfl_drake import plant as _plant
from gpfl_drake.systems import ModelBasedController, ReferenceSource, pd_gains
from gpfl_drake.trajectories import PaperReference
from gpfl_drake.validation import integer, real, real_vector


@dataclass(frozen=True)
class TrackingConfig:
    """Settings of one tracking experiment; defaults are the paper's.

    Attributes
    ----------
    duration : float
        Horizon [s] (5 s in the paper).
    initial_error : float or array_like [n]
        ``e(0) = r(0) − q(0)`` [rad]; 0 for experiment 1, 0.1 (5.73°) on every joint for experiment 2.
        The robot starts at rest (``q̇(0) = ṙ(0) = 0``).
    seed : int
        Seed of the reference frequencies ``F_j ~ N(0.5, 1)``.
    omega, zeta : float
        ``Kp = ω² I``, ``Kd = 2 ζ ω I`` (100 and 2 in the paper).
    q0 : ndarray [n]
        Reference start configuration.
    plant : PlantOptions
        Modelling options of the simulated plant (the true model uses the same).
    """

    duration: float = 5.0
    initial_error: float | np.ndarray = 0.0
    seed: int = 0
    omega: float = 100.0
    zeta: float = 2.0
    q0: np.ndarray = field(default_factory=lambda: NOMINAL_Q0.copy())
    plant: PlantOptions = PlantOptions()

    def __post_init__(self):
        def put(name, value):
            object.__setattr__(self, name, value)

        put("duration", real(self.duration, "TrackingConfig.duration", positive=True))
        if np.ndim(self.initial_error) == 0:
            put("initial_error", real(self.initial_error, "TrackingConfig.initial_error"))
        else:
            put("initial_error", real_vector(self.initial_error, "TrackingConfig.initial_error"))
        put("seed", integer(self.seed, "TrackingConfig.seed", minimum=0))
        put("omega", real(self.omega, "TrackingConfig.omega", positive=True))
        put("zeta", real(self.zeta, "TrackingConfig.zeta", positive=True))
        put("q0", real_vector(self.q0, "TrackingConfig.q0"))
        if not isinstance(self.plant, PlantOptions):
            raise TypeError(f"TrackingConfig.plant must be a PlantOptions, got {self.plant!r}")
        if self.duration < self.plant.time_step:
            raise ValueError(f"TrackingConfig.duration {self.duration} s is shorter than one plant step ({self.plant.time_step} s)")

    def reference(self) -> PaperReference:
        return PaperReference.from_seed(self.q0, self.seed)

    def gains(self):
        return pd_gains(self.omega, self.zeta, len(self.q0))


@dataclass
class TrackingResult:
    """What one simulation produced. Arrays are sampled every plant step, ``t[k] = k dt``.

    ``q, v, r, rd, rdd, tau`` are [T, n]; ``tau[k]`` is the torque applied from ``t[k]`` to ``t[k+1]``.
    """

    name: str
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    r: np.ndarray
    rd: np.ndarray
    rdd: np.ndarray
    tau: np.ndarray
    joint_names: tuple[str, ...]
    wall_time: float

    @property
    def error(self) -> np.ndarray:
        """Tracking error ``e = r − q`` [T, n]."""
        return self.r - self.q

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall-clock second (> 1 is faster than real time)."""
        return float(self.t[-1] / self.wall_time) if self.wall_time > 0 else float("inf")


def exact_model_controller(config: TrackingConfig = TrackingConfig(), law: str = "fl") -> ModelBasedController:
    """The true-model feedback-linearization baseline (Drake's exact inverse dynamics)."""
    plant = make_controller_plant(config.plant)
    kp, kd = config.gains()
    name = {"fl": "exact FL controller", "fl_dce": "exact FL-DCE controller", "ff_pd": "exact FF-PD controller"}.get(law)
    return ModelBasedController(ExactInverseDynamics(plant), law, kp, kd, joint_names=joint_names(plant), name=name)


def run_tracking(
    controller: ModelBasedController | Callable,
    config: TrackingConfig = TrackingConfig(),
    name: str | None = None,
    meshcat=None,
) -> TrackingResult:
    """Simulate reference → controller → iiwa for ``config.duration`` seconds.

    Parameters
    ----------
    controller : System or callable
        A not-yet-used system with the ``ModelBasedController`` ports, or ``f(plant) -> system``.
    meshcat : pydrake.geometry.Meshcat, optional
        Visualize live (never needed headless).
    """
    builder = DiagramBuilder()
    plant, scene_graph, _ = add_iiwa(builder, config.plant)
    n = plant.num_positions()
    if np.shape(config.q0) != (n,):
        raise ValueError(f"TrackingConfig.q0 must have shape ({n},) for this plant, got {np.shape(config.q0)}")
    if np.ndim(config.initial_error) not in (0, 1) or np.size(config.initial_error) not in (1, n):
        raise ValueError(f"TrackingConfig.initial_error must be a scalar or have {n} entries, got {config.initial_error!r}")
    reference = config.reference()
    lower, upper = joint_limits(plant)
    reference.check_limits(lower, upper, config.duration)
    system = controller(plant) if callable(controller) and not hasattr(controller, "get_input_port") else controller
    builder.AddSystem(system)
    source = builder.AddSystem(ReferenceSource(reference))
    builder.Connect(plant.get_state_output_port(), system.GetInputPort("estimated_state"))
    builder.Connect(source.GetOutputPort("desired_state"), system.GetInputPort("desired_state"))
    builder.Connect(source.GetOutputPort("desired_acceleration"), system.GetInputPort("desired_acceleration"))
    builder.Connect(system.GetOutputPort("generalized_force"), plant.get_actuation_input_port())
    dt = config.plant.time_step
    x_log = LogVectorOutput(plant.get_state_output_port(), builder, dt)
    u_log = LogVectorOutput(system.GetOutputPort("generalized_force"), builder, dt)
    r_log = LogVectorOutput(source.GetOutputPort("desired_state"), builder, dt)
    a_log = LogVectorOutput(source.GetOutputPort("desired_acceleration"), builder, dt)
    if meshcat is not None:
        from pydrake.geometry import MeshcatVisualizer

        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)
    diagram = builder.Build()
    diagram.set_name("tracking")

    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    n = plant.num_positions()
    r0, rd0, _ = reference.evaluate(0.0)
    e0 = np.broadcast_to(np.asarray(config.initial_error, dtype=float), (n,))
    if np.any(r0 - e0 < lower) or np.any(r0 - e0 > upper):
        raise ValueError(f"TrackingConfig.initial_error {config.initial_error!r} starts the arm at q(0) = r(0) − e0 = {r0 - e0}, "
                         f"outside the joint limits [{lower}, {upper}]")
    plant_context = plant.GetMyMutableContextFromRoot(context)
    plant.SetPositions(plant_context, r0 - e0)
    plant.SetVelocities(plant_context, rd0)
    if meshcat is not None:
        simulator.set_target_realtime_rate(1.0)
    simulator.Initialize()
    start = time.perf_counter()
    simulator.AdvanceTo(config.duration)
    wall = time.perf_counter() - start

    x = x_log.FindLog(context)
    u = u_log.FindLog(context)
    t = x.sample_times()
    xd, rdd = r_log.FindLog(context).data(), a_log.FindLog(context).data()  # what the controller was given
    r, rd, rdd = xd[:n].T.copy(), xd[n:].T.copy(), rdd.T.copy()
    return TrackingResult(
        name=name or system.get_name(),
        t=t,
        q=x.data()[:n].T.copy(),
        v=x.data()[n:].T.copy(),
        r=r,
        rd=rd,
        rdd=rdd,
        tau=u.data().T.copy(),
        joint_names=joint_names(plant),
        wall_time=wall,
    )


#: Controllers of the study: display name → control law.
GP_CONTROLLERS = {"GP-FL": "fl", "GP-FL-DCE": "fl_dce", "FF-PD": "ff_pd"}
#: Joint-space PD gains of the feed-forward + PD comparison [N·m/rad], [N·m·s/rad]: those of the
#: hand-tuned data-collection controller.
FF_PD_GAINS = (1500.0, 80.0)
EXPERIMENTS = {"no_error": 0.0, "initial_error": 0.1}


def gp_controller(model, controller: str, config: TrackingConfig = TrackingConfig(), joint_names=None,
                  plant_fingerprint=None) -> ModelBasedController:
    """A GP controller by display name (``"GP-FL"``, ``"GP-FL-DCE"`` or ``"FF-PD"``).

    A model for another robot than the one ``config`` simulates (other joints, or another
    :func:`~gpfl_drake.plant.plant_fingerprint`) is refused; ``joint_names`` and
    ``plant_fingerprint`` default to those of that plant.
    """
    if controller not in GP_CONTROLLERS:
        raise ValueError(f"unknown controller {controller!r}; choose from {sorted(GP_CONTROLLERS)}")
    law = GP_CONTROLLERS[controller]
    kp, kd = FF_PD_GAINS if law == "ff_pd" else config.gains()
    kernel = getattr(model, "kernel_name", "model").upper()
    if joint_names is None or plant_fingerprint is None:  # the plant that run_tracking simulates for this config
        plant = make_controller_plant(config.plant)
        joint_names = _plant.joint_names(plant) if joint_names is None else joint_names
        plant_fingerprint = _plant.plant_fingerprint(plant) if plant_fingerprint is None else plant_fingerprint
    return ModelBasedController(model, law, kp, kd, joint_names=joint_names, plant_fingerprint=plant_fingerprint,
                                name=f"{controller} ({kernel})")


def run_study(models: dict, controllers=tuple(GP_CONTROLLERS), experiments=tuple(EXPERIMENTS), base: TrackingConfig = TrackingConfig(),
              progress=None, meshcat=None):
    """Every controller with every model in every experiment, plus the exact-model baseline.

    ``models`` maps a kernel name to a fitted model (empty: the baseline only). Returns
    ``{experiment: {run name: TrackingResult}}`` with run names like ``"GP-FL (SE)"`` and
    ``"exact FL"``. With ``meshcat``, every run is shown live (at real-time rate).
    """
    from dataclasses import replace

    say = progress or (lambda msg: None)
    for what, names, known in (("controllers", controllers, GP_CONTROLLERS), ("experiments", experiments, EXPERIMENTS)):
        if isinstance(names, str) or not all(isinstance(x, str) for x in names):
            raise TypeError(f"{what} must be a sequence of names (e.g. {tuple(known)}), got {names!r}")
        unknown = [x for x in names if x not in known]
        if unknown:
            raise ValueError(f"unknown {what[:-1]} {unknown[0]!r}; choose from {sorted(known)}")
    out = {}
    for experiment in experiments:
        config = replace(base, initial_error=EXPERIMENTS[experiment])
        runs = {}
        result = run_tracking(exact_model_controller(config), config, name="exact FL", meshcat=meshcat)
        runs[result.name] = result
        say(f"  [{experiment}] exact FL: {result.wall_time:.1f} s wall (×{result.realtime_factor:.1f} real time)")
        for kernel, model in models.items():
            for controller in controllers:
                name = f"{controller} ({kernel.upper()})"
                system = gp_controller(model, controller, config)
                result = run_tracking(system, config, name=name, meshcat=meshcat)
                runs[name] = result
                say(f"  [{experiment}] {name}: {result.wall_time:.1f} s wall (×{result.realtime_factor:.1f} real time)")
        out[experiment] = runs
    return out
