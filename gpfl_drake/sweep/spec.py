"""Sweep specifications: a TOML file → a checked :class:`SweepSpec`, refused by name before any work.

A spec names fixed settings and one or more grids; every grid is the Cartesian product of its axes,
and the sweep is the union of its grids (``[grid]`` for one, ``[[grid]]`` repeated for a list)::

    name = "claims"                      # optional: the file's stem
    description = "..."                  # optional

    [learning]                           # fixed LearningConfig settings (the paper's by default)
    duration = 50.0                      # seconds of training data (50 → 5,000 samples)
    subset_size = 500                    # points for the hyperparameter search
    max_iterations = 200                 # L-BFGS iterations
    test_seed = 2
    friction = true                      # GIP with the viscous-friction term

    [tracking]
    duration = 5.0                       # horizon [s]
    zeta = 2.0                           # Kd = 2 ζ ω I
    transient = 1.0                      # the steady-state error is max |e| for t > transient [s]

    [plant]                              # PlantOptions (simulated plant and training data alike)

    [grid]                               # each axis: one value or a list
    reference_seeds = [0, 1, 2, 3]       # TrackingConfig.seed
    train_seeds = [1]                    # LearningConfig.train_seed
    amplitudes = [0.3, 0.6]              # LearningConfig.amplitude [rad]
    torque_noise = [0.0]                 # LearningConfig.torque_noise_std [N·m]
    mismatch = ["none"]                  # model-mismatch scenario (gpfl_drake.sweep.scenarios)
    omegas = [100.0]                     # Kp = ω² I
    controllers = ["exact FL", "GP-FL", "GP-FL-DCE", "FF-PD"]
    kernels = ["se", "gip"]
    experiments = ["no_error", "initial_error"]

An axis left out takes the default shown in :data:`AXES`. Unknown keys, unknown names, empty axes,
repeated values and values of the wrong type are refused with a :class:`SpecError` that names the
file and the key; so is a setting that the library's own configurations refuse (a LearningConfig,
TrackingConfig or PlantOptions is built for every point), and a reference that leaves the joint
limits over the horizon.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from gpfl_drake.app.controllers import EXACT, EXPERIMENTS, GP_CONTROLLERS
from gpfl_drake.app.learning import LearningConfig
from gpfl_drake.experiments import TrackingConfig, check_fits_in_memory
from gpfl_drake.gp_model import KERNELS
from gpfl_drake.plant import PlantOptions, joint_limits, make_controller_plant
from gpfl_drake.sweep.scenarios import MISMATCH_SCENARIOS
from gpfl_drake.validation import boolean, integer, real

#: Every controller a sweep can run: the true-model baseline and the GP controllers.
CONTROLLERS = (EXACT, *GP_CONTROLLERS)


class SpecError(ValueError):
    """A sweep specification that cannot be run; the message names the file and the key."""


def _names(known):
    def check(value, name):
        if not isinstance(value, str):
            raise TypeError(f"{name} must be a name (one of {list(known)}), got {value!r}")
        if value not in known:
            raise ValueError(f"{name}: unknown {value!r}; choose from {list(known)}")
        return value
    return check


def _integer(value, name):
    return integer(value, name, minimum=0)


def _real(value, name):
    return real(value, name, nonnegative=True)


def _positive(value, name):
    return real(value, name, positive=True)


#: Grid axes: name → (check of one value, default values).
AXES = {
    "reference_seeds": (_integer, (0,)),
    "train_seeds": (_integer, (1,)),
    "amplitudes": (_positive, (0.3,)),
    "torque_noise": (_real, (0.0,)),
    "mismatch": (_names(MISMATCH_SCENARIOS), ("none",)),
    "omegas": (_positive, (100.0,)),
    "controllers": (_names(CONTROLLERS), CONTROLLERS),
    "kernels": (_names(KERNELS), tuple(KERNELS)),
    "experiments": (_names(tuple(EXPERIMENTS)), tuple(EXPERIMENTS)),
}
#: Fixed settings: table → key → check. The gridded LearningConfig fields (train_seed, amplitude,
#: torque_noise_std) and TrackingConfig fields (seed, omega) are axes, not fixed settings.
FIXED = {
    "learning": {"duration": _positive, "subset_size": lambda v, n: integer(v, n, minimum=1),
                 "max_iterations": lambda v, n: integer(v, n, minimum=1), "test_seed": _integer, "friction": boolean,
                 "amplitude_measure": _names(("peak", "std")), "limit_margin": _real},
    "tracking": {"duration": _positive, "zeta": _positive, "transient": _real},
}
_TOP = {"name", "description", "grid", "plant", *FIXED}


@dataclass(frozen=True)
class Grid:
    """One grid: the values of every axis (:data:`AXES`); the grid is their Cartesian product."""

    reference_seeds: tuple[int, ...] = AXES["reference_seeds"][1]
    train_seeds: tuple[int, ...] = AXES["train_seeds"][1]
    amplitudes: tuple[float, ...] = AXES["amplitudes"][1]
    torque_noise: tuple[float, ...] = AXES["torque_noise"][1]
    mismatch: tuple[str, ...] = AXES["mismatch"][1]
    omegas: tuple[float, ...] = AXES["omegas"][1]
    controllers: tuple[str, ...] = AXES["controllers"][1]
    kernels: tuple[str, ...] = AXES["kernels"][1]
    experiments: tuple[str, ...] = AXES["experiments"][1]


@dataclass(frozen=True)
class SweepSpec:
    """A checked sweep: its grids and fixed settings (see the module notes for the file format).

    ``learning`` is the LearningConfig every model starts from (its train seed, amplitude and
    torque noise come from the grid); ``tracking`` the TrackingConfig every run starts from (its
    seed, initial error and ω come from the grid); ``transient`` where the steady state begins [s].
    """

    name: str
    grids: tuple[Grid, ...]
    learning: LearningConfig = LearningConfig()
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    transient: float = 1.0
    description: str = ""


def _refuse(source: str, message: str):
    raise SpecError(f"{source}: {message}")


def _table(value, name: str, source: str) -> dict:
    if not isinstance(value, dict):
        _refuse(source, f"{name} must be a table, got {value!r}")
    return value


def _unknown(table: dict, known, where: str, source: str, hint: dict | None = None) -> None:
    for key in table:
        if key not in known:
            extra = f" ({hint[key]})" if hint and key in hint else ""
            _refuse(source, f"unknown key {where}{key!r}{extra}; valid keys are {sorted(known)}")


def _grid(table: dict, name: str, source: str) -> Grid:
    _unknown(table, AXES, f"{name}.", source)
    values = {}
    for axis, (check, _) in AXES.items():
        if axis not in table:
            continue
        raw = table[axis]
        items = raw if isinstance(raw, list) else [raw]
        if not items:
            _refuse(source, f"{name}.{axis} is empty: the sweep would have no tasks")
        try:
            checked = tuple(check(v, f"{name}.{axis}[{k}]") for k, v in enumerate(items))
        except (TypeError, ValueError) as exc:
            _refuse(source, str(exc))
        repeated = sorted({v for v in checked if checked.count(v) > 1}, key=str)
        if repeated:
            _refuse(source, f"{name}.{axis} repeats {repeated[0]!r}")
        values[axis] = checked
    return Grid(**values)


def parse_spec(data: dict, source: str = "<spec>", name: str = "sweep") -> SweepSpec:
    """A :class:`SweepSpec` from the parsed TOML ``data`` (``source`` names it in errors)."""
    _unknown(data, _TOP, "", source, {"grids": "write [[grid]] for a list of grids"})
    for key in ("name", "description"):
        if key in data and not isinstance(data[key], str):
            _refuse(source, f"{key} must be a string, got {data[key]!r}")
    fixed = {}
    for table, checks in FIXED.items():
        values = _table(data.get(table, {}), table, source)
        _unknown(values, checks, f"{table}.", source)
        try:
            fixed[table] = {k: checks[k](v, f"{table}.{k}") for k, v in values.items()}
        except (TypeError, ValueError) as exc:
            _refuse(source, str(exc))
    try:
        plant = PlantOptions.from_dict(_table(data.get("plant", {}), "plant", source))
    except (TypeError, ValueError) as exc:
        _refuse(source, f"plant: {exc}")
    if "grid" not in data:
        _refuse(source, "no [grid]: the sweep would have no tasks")
    raw = data["grid"]
    tables = raw if isinstance(raw, list) else [raw]
    if not tables:
        _refuse(source, "grid is empty: the sweep would have no tasks")
    grids = tuple(_grid(_table(t, "grid" if len(tables) == 1 else f"grid[{k}]", source), "grid" if len(tables) == 1 else f"grid[{k}]", source)
                  for k, t in enumerate(tables))
    tracking = dict(fixed["tracking"])
    transient = tracking.pop("transient", 1.0)
    try:
        learning = LearningConfig(**fixed["learning"], plant=plant)
        base = TrackingConfig(**tracking, plant=plant)
    except (TypeError, ValueError) as exc:
        _refuse(source, str(exc))
    spec = SweepSpec(name=data.get("name", name), grids=grids, learning=learning, tracking=base, transient=transient,
                     description=data.get("description", ""))
    _check_points(spec, source)
    return spec


def _check_points(spec: SweepSpec, source: str) -> None:
    """Build every configuration the grids name, so that a bad point is refused now, by name."""
    plant = make_controller_plant(spec.tracking.plant)
    try:
        check_fits_in_memory(spec.tracking, plant.num_positions())
    except ValueError as exc:
        _refuse(source, str(exc))
    if spec.transient >= spec.tracking.duration:
        _refuse(source, f"tracking.transient {spec.transient:g} s leaves no steady state in a {spec.tracking.duration:g} s horizon")
    lower, upper = joint_limits(plant)
    for k, grid in enumerate(spec.grids):
        where = "grid" if len(spec.grids) == 1 else f"grid[{k}]"
        for seed in grid.reference_seeds:
            try:
                dataclasses.replace(spec.tracking, seed=seed).reference().check_limits(lower, upper, spec.tracking.duration)
            except ValueError as exc:
                _refuse(source, f"{where}.reference_seeds: seed {seed}: {exc}")
        for omega in grid.omegas:
            try:
                dataclasses.replace(spec.tracking, omega=omega)
            except ValueError as exc:
                _refuse(source, f"{where}.omegas: {exc}")
        if set(grid.controllers) - {EXACT}:
            for seed in grid.train_seeds:
                for amplitude in grid.amplitudes:
                    for noise in grid.torque_noise:
                        try:
                            dataclasses.replace(spec.learning, train_seed=seed, amplitude=amplitude, torque_noise_std=noise)
                        except (TypeError, ValueError) as exc:
                            _refuse(source, f"{where}: train seed {seed}, amplitude {amplitude}, torque noise {noise}: {exc}")


def load_spec(path) -> SweepSpec:
    """Read and check the TOML spec file at ``path`` (:class:`SpecError` naming the file and key)."""
    try:
        import tomllib
    except ImportError:  # Python 3.10
        try:
            import tomli as tomllib
        except ImportError:
            raise SpecError("reading a TOML spec needs Python 3.11 (tomllib) or the tomli package") from None
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise SpecError(f"{path}: no such spec file") from None
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise SpecError(f"{path}: not a readable TOML file ({exc})") from None
    return parse_spec(data, str(path), path.stem)
