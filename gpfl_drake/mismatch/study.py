"""The model-mismatch study: what the paper's controllers buy over the model a user has.

On the true robot (by default the iiwa 14 scenario :func:`~gpfl_drake.mismatch.options.default_robot`:
payload, joint friction, link-mass errors, sensor noise; on any robot, e.g.
:func:`~gpfl_drake.mismatch.options.payload_robot` with ``plant=PlantOptions(robot=...)``) data
are collected with the paper's protocol (PD on a filtered noise reference; noisy torques;
accelerations by central differences of noisy velocities);
SE and GIP GPs are fitted black-box (on ``τ``) and residual (on ``τ − τ_nom``, over the model file's
rigid-body model, :mod:`gpfl_drake.residual`). Then the paper's two experiments run, at every
``ω`` of :attr:`MismatchConfig.omegas`, for:

- **nominal FL**: Drake's exact inverse dynamics of the shipped model file (wrong, as a user's URDF is);
- **oracle FL**: the true robot's exact model, friction added analytically (a bound no user has);
- **GP-FL**, **GP-FL-DCE** with SE and GIP, black-box and residual;
- **FF-PD (nominal)**: the nominal inverse dynamics as feed-forward plus the data-collection PD
  (joint-space gains, independent of ω).

Reported: the steady-state error (max |e| for t > 1 s, worst joint) of every run, and the nMSE of
every model (and of the nominal and oracle models) on a test set from the true robot.
:func:`payload_sweep` repeats the learning and tracking over payload masses.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field, replace

import numpy as np

from gpfl_drake.app.controllers import EXPERIMENTS, ff_pd_gains
from gpfl_drake.app.threads import limited_threads
from gpfl_drake.collection import CollectionConfig, collect_dataset
from gpfl_drake.experiments import TrackingConfig, run_tracking
from gpfl_drake.gp import TrainingOptions
from gpfl_drake.gp_model import FILE_KERNELS, KERNELS, train_inverse_dynamics
from gpfl_drake.metrics import nmse_percent, tracking_metrics
from gpfl_drake.mismatch.options import Payload, TrueRobot, default_robot, payload_cylinder
from gpfl_drake.mismatch.world import TrueWorld, check_fits, nominal_model, oracle_model
from gpfl_drake.plant import PlantOptions, joint_limits
from gpfl_drake.progress import bar
from gpfl_drake.residual import train_residual
from gpfl_drake.systems import ModelBasedController, PlausibilityBounds
from gpfl_drake.validation import real

log = logging.getLogger(__name__)

DEG = 180.0 / np.pi
NOMINAL, ORACLE, FF_PD = "nominal FL", "oracle FL", "FF-PD (nominal)"
#: The GP controllers: name → control law.
GP_LAWS = {"GP-FL": "fl", "GP-FL-DCE": "fl_dce"}
#: The two forms of every GP model: name → label suffix.
FORMS = {"black-box": "", "residual": " residual"}


@dataclass(frozen=True)
class MismatchConfig:
    """Settings of the study (defaults: the README's run, sized for under 5 minutes on 2 cores).

    Attributes
    ----------
    robot : TrueRobot
        The true robot (default :func:`default_robot`, the iiwa 14 scenario); it must fit the robot
        of ``plant`` (:meth:`~gpfl_drake.mismatch.options.TrueRobot.check_fits`: refused by name when made).
    plant : PlantOptions
        Which robot (``PlantOptions(robot=...)``, default the iiwa 14) and its modelling options, for
        the nominal model and the true robot's plant.
    train_duration, test_duration : float
        Seconds of data per set (the paper's 50 s, 5,000 samples, is shortened here: 15 s → 1,500).
    train_seed, test_seed : int
    amplitude, limit_margin : float
        Largest excursion of the data-collection reference [rad] and the distance it keeps from
        the joint limits [rad]: the narrow ±0.3 rad data, 0.2 rad clear of the limits (the study's
        own protocol, not the library's default data rule).
    subset_size, max_iterations : int
        Points and L-BFGS iterations of the hyperparameter search (the paper's job: 500, 200); for
        LIP, of its one search (no selection step; its Gram matrix is ``n · subset_size`` square).
    kernels : tuple of str
        Of ``"se"``, ``"gip"`` (default both) and ``"lip"``; the posterior on all training points.
    omegas : tuple of float
        The ``ω`` of ``Kp = ω² I``, ``Kd = 2ζω I`` at which both experiments run; must hold 100.
    low_omega : float
        The compliant ``ω`` of the README's table; one of ``omegas``.
    zeta, horizon, reference_seed :
        As :class:`~gpfl_drake.experiments.TrackingConfig` (``duration``, ``seed``).
    """

    robot: TrueRobot = field(default_factory=default_robot)
    plant: PlantOptions = PlantOptions()
    train_duration: float = 15.0
    test_duration: float = 10.0
    train_seed: int = 1
    test_seed: int = 2
    amplitude: float = 0.3
    limit_margin: float = 0.2
    subset_size: int = 250
    max_iterations: int = 50
    kernels: tuple = KERNELS
    omegas: tuple = (10.0, 30.0, 100.0)
    low_omega: float = 10.0
    zeta: float = 2.0
    horizon: float = 5.0
    reference_seed: int = 0

    def __post_init__(self):
        if not isinstance(self.robot, TrueRobot):
            raise TypeError(f"MismatchConfig.robot must be a TrueRobot, got {self.robot!r}")
        if not isinstance(self.plant, PlantOptions):
            raise TypeError(f"MismatchConfig.plant must be a PlantOptions, got {self.plant!r}")
        try:
            check_fits(self.robot, self.plant)
        except ValueError as exc:
            raise ValueError(f"MismatchConfig.robot does not fit robot {self.plant.robot.name!r}: {exc}") from None
        for seed in (self.train_seed, self.test_seed):
            self.collection(seed, self.train_duration)
        self.collection(self.test_seed, self.test_duration)
        self.training_options()
        kernels = tuple(self.kernels) if not isinstance(self.kernels, str) else None
        if not kernels or any(k not in FILE_KERNELS for k in kernels):
            raise ValueError(f"MismatchConfig.kernels must be a sequence from {FILE_KERNELS}, got {self.kernels!r}")
        object.__setattr__(self, "kernels", kernels)
        omegas = tuple(sorted({real(w, "MismatchConfig.omegas", positive=True) for w in np.atleast_1d(self.omegas)}))
        if 100.0 not in omegas:
            raise ValueError(f"MismatchConfig.omegas must hold the paper's ω = 100, got {omegas}")
        object.__setattr__(self, "omegas", omegas)
        object.__setattr__(self, "low_omega", real(self.low_omega, "MismatchConfig.low_omega", positive=True))
        if self.low_omega not in omegas:
            raise ValueError(f"MismatchConfig.low_omega {self.low_omega} must be one of omegas {omegas}")
        for w in omegas:
            self.tracking(w)

    def collection(self, seed: int, duration: float) -> CollectionConfig:
        return CollectionConfig(duration=duration, seed=seed, amplitude=self.amplitude, limit_margin=self.limit_margin, plant=self.plant)

    def training_options(self, kernel: str = "gip") -> TrainingOptions:
        """The hyperparameter search of ``kernel``'s models (LIP: one search, no selection step)."""
        lip = {"selection_size": 0} if kernel == "lip" else {}
        return TrainingOptions(subset_size=self.subset_size, max_iterations=self.max_iterations, seed=self.train_seed, verbose=False, **lip)

    def tracking(self, omega: float, experiment: str = "no_error") -> TrackingConfig:
        return TrackingConfig(duration=self.horizon, initial_error=EXPERIMENTS[experiment], seed=self.reference_seed,
                              omega=omega, zeta=self.zeta, plant=self.plant)

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["robot"], d["plant"] = self.robot.to_dict(), self.plant.to_dict()
        d["kernels"], d["omegas"] = list(self.kernels), list(self.omegas)
        return d


def collect(config: MismatchConfig, robot: TrueRobot | None = None, progress=None):
    """The training and test sets, both from the true robot (``robot``, default ``config.robot``)."""
    robot = config.robot if robot is None else robot
    sets = {}
    for which, seed, duration in (("train", config.train_seed, config.train_duration), ("test", config.test_seed, config.test_duration)):
        data = collect_dataset(config.collection(seed, duration), progress=progress, world=TrueWorld(robot))
        sets[which] = data
    return sets["train"], sets["test"]


def learn(config: MismatchConfig, train, nominal, progress=None) -> dict:
    """``{(kernel, form): model}``: every kernel fitted black-box (on ``τ``) and residual (on ``τ − τ_nom``)."""
    models = {}
    for kernel in config.kernels:
        options = config.training_options(kernel)
        for form in FORMS:
            start = time.perf_counter()
            if form == "black-box":
                models[kernel, form] = train_inverse_dynamics(train, kernel, options=options)
            else:
                models[kernel, form] = train_residual(train, nominal, kernel, options=options)
            log.info(f"  {kernel.upper()} {form} trained in {time.perf_counter() - start:.1f} s")
    return models


def model_label(kernel: str, form: str) -> str:
    return f"{kernel.upper()}{FORMS[form]}"


def accuracy(models: dict, nominal, oracle, test) -> dict:
    """nMSE [%] per joint on ``test`` of the nominal and oracle models and of every learned one."""
    table = {"nominal (URDF)": nominal, "oracle": oracle, **{model_label(*key): m for key, m in models.items()}}
    return {name: nmse_percent(np.asarray(m.inverse_dynamics(test.q, test.v, test.vdot)), test.tau).tolist()
            for name, m in table.items()}


def controllers(models: dict, nominal, oracle, true_fingerprint: str, config: TrackingConfig) -> list:
    """``[(label, factory)]`` of the study's ω-dependent controllers (each factory makes a fresh
    system), each checked against the robot its model claims to describe: the nominal model against
    the URDF's plant, every other model against the true robot's fingerprint."""
    kp, kd = config.gains()
    names = nominal.joint_names
    bounds = PlausibilityBounds.from_robot(config.plant)

    def make(model, law, fingerprint, label, gains=(kp, kd)):
        return lambda: ModelBasedController(model, law, *gains, joint_names=names, plant_fingerprint=fingerprint, name=label,
                                            bounds=bounds)

    jobs = [(NOMINAL, make(nominal, "fl", nominal.fingerprint, NOMINAL)), (ORACLE, make(oracle, "fl", true_fingerprint, ORACLE))]
    for (kernel, form), model in models.items():
        for controller, law in GP_LAWS.items():
            label = f"{controller} ({model_label(kernel, form)})"
            jobs.append((label, make(model, law, true_fingerprint, label)))
    return jobs


#: The early window [s] of :func:`steady_state`: after the transient, while the reference stays near
#: the training data (its amplitude 0.165 t within their ±0.3 rad to 10 %; its speed, under their
#: 0.8-1.6 rad/s per joint until about 1.5 s, reaches 3 rad/s at 2 s).
EARLY_WINDOW = (1.0, 2.0)


def steady_state(result) -> dict:
    """``{"error_deg", "joint", "early_deg", "failed", "failure_time"}``: max |e| for t > 1 s (worst
    joint, degrees), and ``early_deg`` the same over :data:`EARLY_WINDOW` (None if the horizon ends first).

    A run whose controller raised (a non-finite torque) has ``error_deg = nan`` and ``stopped``, the message.
    """
    m = tracking_metrics(result.t, result.error, result.tau)
    after = np.asarray(m["max_error_after"], dtype=float)
    worst = int(np.nanargmax(after)) if np.any(np.isfinite(after)) else 0
    early = (result.t > EARLY_WINDOW[0]) & (result.t <= EARLY_WINDOW[1])
    early_deg = float(np.abs(result.error[early]).max() * DEG) if result.t[-1] >= EARLY_WINDOW[1] else None
    return {"error_deg": float(after[worst] * DEG), "joint": worst + 1, "early_deg": early_deg, "failed": m["failed"],
            "failure_time": m["failure_time"]}


def track(config: MismatchConfig, models: dict, nominal, oracle, true_fingerprint: str, robot: TrueRobot,
          omegas=None, experiments=tuple(EXPERIMENTS), progress=None) -> dict:
    """``{experiment: {label: {ω: steady_state}}}`` (FF-PD under the key ``"any"``: its gains do not depend on ω)."""
    omegas = config.omegas if omegas is None else tuple(omegas)
    reference = config.tracking(100.0).reference()
    reference.check_limits(*joint_limits(nominal.plant), config.horizon)
    out = {e: {} for e in experiments}
    total = len(experiments) * (1 + len(omegas) * (2 + len(GP_LAWS) * len(models)))
    with bar(total, "mismatch runs", progress, unit="run") as shown:
        for experiment in experiments:
            runs = out[experiment]
            base = config.tracking(100.0, experiment)
            ff = ModelBasedController(nominal, "ff_pd", *ff_pd_gains(config.plant), joint_names=nominal.joint_names,
                                      bounds=PlausibilityBounds.from_robot(config.plant),
                                      plant_fingerprint=nominal.fingerprint, name=FF_PD)
            runs[FF_PD] = {"any": steady_state(run_tracking(ff, base, label=FF_PD, reference=reference, world=TrueWorld(robot)))}
            shown.update(1)
            for omega in omegas:
                tracking = replace(base, omega=omega)
                for label, make in controllers(models, nominal, oracle, true_fingerprint, tracking):
                    try:
                        entry = steady_state(run_tracking(make(), tracking, label=label, reference=reference, world=TrueWorld(robot)))
                    except RuntimeError as exc:  # the controller could not compute a finite torque: the run stops
                        entry = {"error_deg": float("nan"), "joint": 0, "early_deg": None, "failed": True, "failure_time": None,
                                 "stopped": str(exc)}
                    runs.setdefault(label, {})[omega] = entry
                    shown.set_postfix_str(f"{experiment} ω={omega:g}: {label}")
                    shown.update(1)
    return out


def run_mismatch_study(config: MismatchConfig = MismatchConfig(), progress=None) -> dict:
    """The whole study: collect, fit, score, track. Returns a JSON-able dict (``config``,
    ``nmse_percent``, ``steady_state``, ``seconds``)."""
    start = time.perf_counter()
    with limited_threads(1):
        nominal, oracle = nominal_model(config.plant), oracle_model(config.robot, config.plant)
        log.info(f"collecting {config.train_duration:g} s + {config.test_duration:g} s of data on the true robot")
        train, test = collect(config, progress=progress)
        models = learn(config, train, nominal, progress)
        nmse = accuracy(models, nominal, oracle, test)
        seconds = {"learning": time.perf_counter() - start}
        steady = track(config, models, nominal, oracle, train.plant_fingerprint, config.robot, progress=progress)
    seconds["total"] = time.perf_counter() - start
    return {"config": config.to_dict(), "num_train": len(train), "num_test": len(test), "nmse_percent": nmse,
            "steady_state": steady, "seconds": seconds}


def with_payload_mass(robot: TrueRobot, mass: float) -> TrueRobot:
    """``robot`` with its payload's mass set to ``mass`` [kg], its inertia scaled with it (same shape,
    frame and centre of mass); 0 removes it. A robot without a payload gets
    :func:`~gpfl_drake.mismatch.options.payload_cylinder` on its end-effector frame."""
    mass = real(mass, "payload mass", nonnegative=True)
    if mass == 0:
        return replace(robot, payload=Payload())
    shape = robot.payload if robot.payload.mass > 0 else payload_cylinder(mass)
    scale = mass / shape.mass
    return replace(robot, payload=replace(shape, mass=mass, inertia=tuple(scale * x for x in shape.inertia)))


#: The payload sweep's masses, in rated payloads of the robot (0, 3.5, 7, 10.5 and 14 kg on the iiwa 14).
SWEEP_FRACTIONS = (0.0, 0.25, 0.5, 0.75, 1.0)


def sweep_masses(plant: PlantOptions = PlantOptions()) -> tuple[float, ...]:
    """The default masses of :func:`payload_sweep` [kg]: :data:`SWEEP_FRACTIONS` of the robot's rated
    payload; a robot that states none is refused by name (give the masses)."""
    rated = plant.robot.rated_payload
    if rated is None:
        raise ValueError(f"robot {plant.robot.name!r} states no rated payload: give the payload sweep its masses")
    return tuple(f * rated for f in SWEEP_FRACTIONS)


def payload_sweep(config: MismatchConfig = MismatchConfig(), masses=None, omegas=None,
                  experiment: str = "no_error", progress=None) -> dict:
    """For each payload mass (default :func:`sweep_masses`): data, models and tracking on that robot
    (experiment ``experiment`` at ``omegas``, default ``(config.low_omega, 100)``). Every robot is
    checked against ``config.plant``'s before any work. Returns ``{"masses", "rated_payload",
    "steady_state": {mass: {label: {ω: ...}}}, "nmse_percent": {mass: ...}, "seconds"}``."""
    omegas = tuple(omegas) if omegas is not None else (config.low_omega, 100.0)
    masses = sweep_masses(config.plant) if masses is None else tuple(real(m, "payload mass", nonnegative=True) for m in masses)
    if not masses:
        raise ValueError("payload_sweep needs at least one payload mass")
    for mass in masses:
        check_fits(with_payload_mass(config.robot, mass), config.plant)
    start = time.perf_counter()
    out = {"masses": list(masses), "rated_payload": config.plant.robot.rated_payload, "omegas": list(omegas), "experiment": experiment,
           "steady_state": {}, "nmse_percent": {}}
    with limited_threads(1):
        nominal = nominal_model(config.plant)
        for mass in masses:
            robot = with_payload_mass(config.robot, mass)
            log.info(f"payload {mass:g} kg")
            oracle = oracle_model(robot, config.plant)
            train, test = collect(config, robot, progress)
            models = learn(config, train, nominal, progress)
            out["nmse_percent"][str(mass)] = accuracy(models, nominal, oracle, test)
            out["steady_state"][str(mass)] = track(config, models, nominal, oracle, train.plant_fingerprint, robot,
                                                   omegas, (experiment,), progress)[experiment]
    out["seconds"] = time.perf_counter() - start
    return out
