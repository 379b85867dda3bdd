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
    lip_points = 500                     # the LIP model's posterior points (kernel "lip")

    [tracking]
    duration = 5.0                       # horizon [s]
    zeta = 2.0                           # Kd = 2 ζ ω I
    transient = 1.0                      # the steady-state error is max |e| for t > transient [s]

    [plant]                              # PlantOptions but the robot (simulated plant and training data alike)
    reflected_inertia = true

    [grid]                               # each axis: one value or a list
    robots = ["iiwa14", "panda"]         # shipped robots or YAML robot descriptions (gpfl_drake.robot)
    reference_seeds = [0, 1, 2, 3]       # TrackingConfig.seed
    train_seeds = [1]                    # LearningConfig.train_seed
    amplitudes = [0.3, 0.6]              # LearningConfig.amplitude [rad]
    torque_noise = [0.0]                 # LearningConfig.torque_noise_std [N·m]
    mismatch = ["none"]                  # model-mismatch scenario (gpfl_drake.sweep.scenarios)
    omegas = [100.0]                     # Kp = ω² I
    controllers = ["exact FL", "GP-FL", "GP-FL-DCE", "FF-PD"]
    kernels = ["se", "gip"]              # or "lip"
    experiments = ["no_error", "initial_error"]

An axis left out takes the default shown in :data:`AXES`. The robot is an axis (``robots``), never a
``[plant]`` key: every task's plant is ``[plant]``'s options on its grid point's robot, and each
robot's own defaults (``q0``, limit margin, collection gains) apply to its tasks. A robot is a
shipped robot's name or a YAML file's path (relative to the spec file's folder); one that does not
load is refused naming ``grid.robots[k]``, and so is a mismatch scenario that does not fit a robot.

Unknown keys, unknown names, empty axes, repeated values and values of the wrong type are refused
with a :class:`SpecError` that names the file and the key; so is a name that is not a plain folder
name (:data:`NAME_PATTERN`: the results go to ``out/sweeps/<name>``), a spec of more than
``max_tasks`` tasks (:data:`MAX_TASKS`, counted from the axes by :func:`task_count` before anything
is expanded, with the memory they would take), a setting that the library's own configurations
refuse (a LearningConfig, TrackingConfig or PlantOptions is built for every point and robot), and a
reference that leaves the robot's joint limits over the horizon.
"""

from __future__ import annotations

import dataclasses
import os
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from pydrake.systems.framework import DiagramBuilder

from gpfl_drake.app.controllers import EXACT, EXPERIMENTS, GP_CONTROLLERS
from gpfl_drake.app.learning import LearningConfig
from gpfl_drake.experiments import TrackingConfig, _available_memory, check_fits_in_memory
from gpfl_drake.gp import NOISE_RULES
from gpfl_drake.gp_model import FILE_KERNELS, KERNELS
from gpfl_drake.plant import PlantOptions, joint_limits, make_controller_plant
from gpfl_drake.robot import DEFAULT_ROBOT, RobotDescription, load_robot
from gpfl_drake.sweep.scenarios import MISMATCH_SCENARIOS, scenario_world
from gpfl_drake.validation import boolean, integer, real

#: Every controller a sweep can run: the true-model baseline and the GP controllers.
CONTROLLERS = (EXACT, *GP_CONTROLLERS)
#: Tasks a spec may have unless the caller allows more (``max_tasks``; ``--allow-large`` on the
#: command line): about 40 hours of runs on one worker at 1.5 s per task.
MAX_TASKS = 100_000
#: Memory one task takes in the sweep's parent [bytes], rounded up from a measurement: its row as
#: read back from the results file, twice (before and after the run; about 7.4 kB each), and its
#: Task with its configuration (about 2 kB).
TASK_BYTES = 20_000
#: A spec's name, the folder of its results (``out/sweeps/<name>``): letters, digits, ``-``, ``_``
#: and ``.``, not starting with a dot, at most 100 characters.
NAME_PATTERN = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,99}")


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


def _robot(value, name):
    """``value`` if it names a robot that loads (:func:`~gpfl_drake.robot.load_robot`: a shipped
    robot's name or a YAML file's path), else a ValueError naming ``name`` and what is wrong."""
    if not isinstance(value, str):
        raise TypeError(f"{name} must be a robot's name or a YAML file's path, got {value!r}")
    try:
        load_robot(value)
    except (OSError, TypeError, ValueError) as exc:
        raise ValueError(f"{name}: {exc}") from None
    return value


def _is_path(value: str) -> bool:
    """Whether :func:`~gpfl_drake.robot.load_robot` reads ``value`` as a file's path, not a name."""
    return Path(value).suffix.lower() in (".yaml", ".yml") or "/" in value or os.sep in value


#: Grid axes: name → (check of one value, default values).
AXES = {
    "robots": (_robot, (DEFAULT_ROBOT,)),
    "reference_seeds": (_integer, (0,)),
    "train_seeds": (_integer, (1,)),
    "amplitudes": (_positive, (LearningConfig.amplitude,)),
    "torque_noise": (_real, (0.0,)),
    "mismatch": (_names(MISMATCH_SCENARIOS), ("none",)),
    "omegas": (_positive, (100.0,)),
    "controllers": (_names(CONTROLLERS), CONTROLLERS),
    "kernels": (_names(FILE_KERNELS), tuple(KERNELS)),
    "experiments": (_names(tuple(EXPERIMENTS)), tuple(EXPERIMENTS)),
}
#: Fixed settings: table → key → check. The gridded LearningConfig fields (train_seed, amplitude,
#: torque_noise_std) and TrackingConfig fields (seed, omega) are axes, not fixed settings.
FIXED = {
    "learning": {"duration": _positive, "subset_size": lambda v, n: integer(v, n, minimum=1),
                 "max_iterations": lambda v, n: integer(v, n, minimum=1), "test_seed": _integer, "friction": boolean,
                 "amplitude_measure": _names(("peak", "std")), "limit_margin": _real,
                 "lip_points": lambda v, n: integer(v, n, minimum=2), "lip_subset": lambda v, n: integer(v, n, minimum=2),
                 "lip_iterations": lambda v, n: integer(v, n, minimum=1), "noise_rule": _names(NOISE_RULES)},
    "tracking": {"duration": _positive, "zeta": _positive, "transient": _real},
}
_TOP = {"name", "description", "grid", "plant", *FIXED}


@dataclass(frozen=True)
class Grid:
    """One grid: the values of every axis (:data:`AXES`); the grid is their Cartesian product.
    ``robots`` holds shipped robots' names and YAML files' absolute paths."""

    robots: tuple[str, ...] = AXES["robots"][1]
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

    ``learning`` and ``tracking`` hold the ``[learning]`` and ``[tracking]`` settings the spec gives
    (``tracking`` without ``transient``, where the steady state begins [s]); ``plant`` the
    ``[plant]`` options, on the default robot. The configurations of a robot's tasks are
    :meth:`learning_config` (every model starts from it: its train seed, amplitude and torque
    noise come from the grid) and :meth:`tracking_config` (every run starts from it: its seed,
    initial error and ω come from the grid), each with that robot's own defaults.
    """

    name: str
    grids: tuple[Grid, ...]
    learning: Mapping[str, Any] = field(default_factory=dict)
    tracking: Mapping[str, Any] = field(default_factory=dict)
    plant: PlantOptions = PlantOptions()
    transient: float = 1.0
    description: str = ""

    @property
    def robots(self) -> tuple[str, ...]:
        """Every grid's robots, each once, in the grids' order."""
        return tuple(dict.fromkeys(r for g in self.grids for r in g.robots))

    def plant_options(self, robot: str | RobotDescription) -> PlantOptions:
        """``plant`` on ``robot`` (a name, a YAML file's path or a description)."""
        return dataclasses.replace(self.plant, robot=load_robot(robot))

    def learning_config(self, robot: str | RobotDescription) -> LearningConfig:
        """The LearningConfig of ``robot``'s models: the spec's settings on :meth:`plant_options`,
        the rest the robot's (its limit margin) and ``LearningConfig()``'s."""
        return LearningConfig(**self.learning, plant=self.plant_options(robot))

    def tracking_config(self, robot: str | RobotDescription) -> TrackingConfig:
        """The TrackingConfig of ``robot``'s runs: the spec's settings on :meth:`plant_options`
        (``q0`` the robot's)."""
        return TrackingConfig(**self.tracking, plant=self.plant_options(robot))


def grid_tasks(grid: Grid) -> int:
    """The tasks of one grid, counted from its axes (what :func:`~gpfl_drake.sweep.tasks.expand`
    makes of it alone): the exact baseline has no model, FF-PD no ω."""
    models = len(grid.train_seeds) * len(grid.amplitudes) * len(grid.torque_noise) * len(grid.kernels)
    runs = len(grid.robots) * len(grid.experiments) * len(grid.mismatch) * len(grid.reference_seeds)
    count = 0
    for controller in grid.controllers:
        if controller == EXACT:
            count += runs * len(grid.omegas)
        elif GP_CONTROLLERS[controller] == "ff_pd":
            count += runs * models
        else:
            count += runs * len(grid.omegas) * models
    return count


def task_count(grids) -> int:
    """The tasks of a spec's grids (a :class:`SweepSpec` or its grids), counted without expanding
    them: exact for one grid, an upper bound for several (grids that overlap share their tasks)."""
    grids = grids.grids if isinstance(grids, SweepSpec) else tuple(grids)
    return sum(grid_tasks(g) for g in grids)


def check_size(grids, max_tasks: int | None = MAX_TASKS, source: str = "<spec>") -> int:
    """The task count of ``grids`` (:func:`task_count`), or a :class:`SpecError` with the count and
    the memory its tasks would take when there are more than ``max_tasks`` (None: no limit), or when
    they would not fit in the memory available (whatever ``max_tasks``)."""
    grids = grids.grids if isinstance(grids, SweepSpec) else tuple(grids)
    if max_tasks is not None:
        max_tasks = integer(max_tasks, "max_tasks", minimum=1)
    count = task_count(grids)
    need = count * TASK_BYTES
    size = f"{'up to ' if len(grids) > 1 else ''}{count:,} tasks (about {need / 2**30:.2f} GiB to hold them in memory)"
    if max_tasks is not None and count > max_tasks:
        _refuse(source, f"the grids expand to {size}, more than the limit of {max_tasks:,}: split the sweep into smaller "
                        "specs, or allow more (max_tasks; --allow-large on the command line)")
    have = _available_memory()
    if have is not None and need > have:
        _refuse(source, f"the grids expand to {size}, more than the {have / 2**30:.2f} GiB of memory available: "
                        "split the sweep into smaller specs")
    return count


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


def _grid(table: dict, name: str, source: str, base: Path | None = None) -> Grid:
    _unknown(table, AXES, f"{name}.", source)
    values = {}
    for axis, (check, _) in AXES.items():
        if axis not in table:
            continue
        raw = table[axis]
        items = raw if isinstance(raw, list) else [raw]
        if axis == "robots":  # a YAML file's path from the spec's folder, made absolute
            items = [_robot_path(v, base) for v in items]
        if not items:
            _refuse(source, f"{name}.{axis} is empty: the sweep would have no tasks")
        try:
            checked = tuple(check(v, f"{name}.{axis}[{k}]") for k, v in enumerate(items))
        except (TypeError, ValueError) as exc:
            _refuse(source, str(exc))
        repeated = [v for v, n in Counter(checked).items() if n > 1]
        if repeated:
            _refuse(source, f"{name}.{axis} repeats {repeated[0]!r}")
        values[axis] = checked
    return Grid(**values)


def _robot_path(value, base: Path | None):
    """A YAML robot description's path as an absolute path (a relative one from ``base``, default the
    working directory); a name or a value of another type as it is."""
    if not isinstance(value, str) or not _is_path(value):
        return value
    try:
        path = Path(value).expanduser()
        return str(path if path.is_absolute() else (base or Path.cwd()) / path)
    except (RuntimeError, ValueError):  # "~user" of no user; the check refuses it as it is
        return value


def _check_robots(grids, source: str) -> None:
    """Refuse two different robots of one name in a spec: the summaries tell robots by their names."""
    named = {}
    for k, grid in enumerate(grids):
        where = "grid" if len(grids) == 1 else f"grid[{k}]"
        for j, value in enumerate(grid.robots):
            robot = load_robot(value)
            seen = named.setdefault(robot.name, (robot, value))
            if seen[0] != robot:
                _refuse(source, f"{where}.robots[{j}]: {value!r} and {seen[1]!r} are different robots of one name, "
                                f"{robot.name!r}: give them names of their own (the name field of a robot description)")


def check_name(name, source: str = "<spec>", stem: bool = False) -> str:
    """``name`` if it is a plain folder name (:data:`NAME_PATTERN`), else a :class:`SpecError`
    (``stem``: the name is the spec file's stem, not a ``name`` key)."""
    if isinstance(name, str) and NAME_PATTERN.fullmatch(name):
        return name
    what = f"the file name {name!r} (the spec's name when it has no name key)" if stem else f"name {name!r}"
    _refuse(source, f"{what} is not a plain name: use letters, digits, '-', '_' and '.', not starting with a dot, "
                    "at most 100 characters (it names the results folder out/sweeps/<name>)"
                    + ("; set name = \"...\" in the spec" if stem else ""))


def parse_spec(data: dict, source: str = "<spec>", name: str = "sweep", max_tasks: int | None = MAX_TASKS,
               base: str | os.PathLike | None = None) -> SweepSpec:
    """A :class:`SweepSpec` from the parsed TOML ``data`` (``source`` names it in errors; ``name`` is
    its name when ``data`` has none; ``base`` the folder a relative robot path is taken from,
    default the working directory). A spec of more than ``max_tasks`` tasks (None: no limit) is
    refused (:func:`check_size`) before its points are built."""
    _unknown(data, _TOP, "", source, {"grids": "write [[grid]] for a list of grids"})
    for key in ("name", "description"):
        if key in data and not isinstance(data[key], str):
            _refuse(source, f"{key} must be a string, got {data[key]!r}")
    name = check_name(data["name"], source) if "name" in data else check_name(name, source, stem=True)
    fixed = {}
    for table, checks in FIXED.items():
        values = _table(data.get(table, {}), table, source)
        _unknown(values, checks, f"{table}.", source)
        try:
            fixed[table] = {k: checks[k](v, f"{table}.{k}") for k, v in values.items()}
        except (TypeError, ValueError) as exc:
            _refuse(source, str(exc))
    plant_table = _table(data.get("plant", {}), "plant", source)
    if "robot" in plant_table:
        _refuse(source, "plant.robot: the robot of a sweep is a grid axis: write robots = [...] in [grid] "
                        "(shipped robots' names or YAML robot descriptions)")
    try:
        plant = PlantOptions.from_dict(plant_table)
    except (TypeError, ValueError) as exc:
        _refuse(source, f"plant: {exc}")
    if "grid" not in data:
        _refuse(source, "no [grid]: the sweep would have no tasks")
    raw = data["grid"]
    tables = raw if isinstance(raw, list) else [raw]
    if not tables:
        _refuse(source, "grid is empty: the sweep would have no tasks")
    base = None if base is None else Path(base)
    grids = tuple(_grid(_table(t, "grid" if len(tables) == 1 else f"grid[{k}]", source), "grid" if len(tables) == 1 else f"grid[{k}]",
                        source, base)
                  for k, t in enumerate(tables))
    check_size(grids, max_tasks, source)
    _check_robots(grids, source)
    tracking = dict(fixed["tracking"])
    transient = tracking.pop("transient", 1.0)
    spec = SweepSpec(name=name, grids=grids, learning=fixed["learning"], tracking=tracking, plant=plant, transient=transient,
                     description=data.get("description", ""))
    _check_points(spec, source)
    return spec


def _check_points(spec: SweepSpec, source: str) -> None:
    """Build every configuration the grids name, on each of their robots, so that a bad point is
    refused now, by name."""
    checked = {}  # robot → (its learning and tracking configurations, its joint limits)
    fits = set()  # (robot, scenario) pairs whose world was built
    for k, grid in enumerate(spec.grids):
        where = "grid" if len(spec.grids) == 1 else f"grid[{k}]"
        for j, robot in enumerate(grid.robots):
            on = "" if grid.robots == (DEFAULT_ROBOT,) else f" (robot {load_robot(robot).name!r}, {where}.robots[{j}])"
            if robot not in checked:
                try:
                    learning, tracking = spec.learning_config(robot), spec.tracking_config(robot)
                except (TypeError, ValueError) as exc:
                    _refuse(source, f"{exc}{on}")
                plant = make_controller_plant(tracking.plant)
                try:
                    check_fits_in_memory(tracking, plant.num_positions())
                except ValueError as exc:
                    _refuse(source, f"{exc}{on}")
                if spec.transient >= tracking.duration:
                    _refuse(source, f"tracking.transient {spec.transient:g} s leaves no steady state in a {tracking.duration:g} s horizon")
                checked[robot] = learning, tracking, joint_limits(plant)
            learning, tracking, (lower, upper) = checked[robot]
            _check_references(tracking, grid.reference_seeds, lower, upper, where, source, on)
            for omega in grid.omegas:
                try:
                    dataclasses.replace(tracking, omega=omega)
                except ValueError as exc:
                    _refuse(source, f"{where}.omegas: {exc}{on}")
            for scenario in grid.mismatch:
                if scenario != "none" and (robot, scenario) not in fits:
                    _check_scenario(scenario, tracking.plant, f"{where}.mismatch", source, on)
                    fits.add((robot, scenario))
            if set(grid.controllers) - {EXACT}:
                for seed in grid.train_seeds:
                    for amplitude in grid.amplitudes:
                        for noise in grid.torque_noise:
                            try:
                                dataclasses.replace(learning, train_seed=seed, amplitude=amplitude, torque_noise_std=noise)
                            except (TypeError, ValueError) as exc:
                                _refuse(source, f"{where}: train seed {seed}, amplitude {amplitude}, torque noise {noise}: {exc}{on}")


def _check_scenario(scenario: str, plant: PlantOptions, where: str, source: str, on: str) -> None:
    """Refuse a mismatch scenario whose world cannot be built on ``plant``'s robot (a scenario of
    another robot's links, say), naming the scenario and the robot."""
    try:
        scenario_world(scenario)(DiagramBuilder(), plant)
    except Exception as exc:  # whatever building the world raises: the scenario does not fit this robot
        _refuse(source, f"{where}: scenario {scenario!r} does not fit robot {plant.robot.name!r}{on}: {type(exc).__name__}: {exc}")


#: Distance from a joint limit [rad] within which a reference point is checked by the reference's own
#: check, not by the quick one (far above the rounding of either).
_SLACK = 1e-9
#: Time step [s] of the grid on which references are checked (both checks use it).
_DT = 1e-4
#: Reference points the quick check evaluates at once (its memory bound: 3 × 8 B × this).
_CHUNK = 1 << 20


def _check_references(tracking: TrackingConfig, seeds, lower, upper, where: str, source: str, on: str = "") -> None:
    """Refuse the first seed (in the grid's order) whose reference leaves the joint limits within
    the horizon, with the message of :meth:`~gpfl_drake.trajectories.PaperReference.check_limits`.

    ``r_j(t) = q0_j + A t sin(2π F_j t)`` is within ``A t`` of ``q0_j``, so before ``t = room_j / A``
    (``room_j``: the distance from ``q0_j`` to joint j's nearer limit) it cannot leave them, whatever
    the seed: no seed is drawn when ``A × horizon`` fits on every joint, and otherwise only the rest
    of the horizon of the joints it does not fit is evaluated, on ``check_limits``' time grid (step
    :data:`_DT`), for many seeds at once, in blocks of about :data:`_CHUNK` points, earliest first,
    until every seed of the chunk has come near a limit. A seed that comes within :data:`_SLACK` of a limit there is checked by
    ``check_limits`` itself, which refuses it (or finds it inside after all)."""
    base = tracking.reference()
    q0, rate, horizon = base.q0, base.amplitude_rate, tracking.duration
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    room = np.minimum(q0 - lower, upper - q0) - _SLACK
    risky = np.flatnonzero(rate * horizon >= room)
    if not risky.size:
        return
    count = int(np.floor(horizon / _DT + 0.5)) + 1  # check_limits' grid: t = k dt, k = 0 … count − 1
    # before step first[j], A t < room_j: joint j cannot be near a limit
    first = {j: max(0, min(count, int(np.floor(room[j] / (rate * _DT))) - 1)) for j in risky}
    window = max(1, sum(count - k for k in first.values()))
    step = max(1, _CHUNK // window)
    seeds = list(seeds)
    for begin in range(0, len(seeds), step):
        chunk = seeds[begin:begin + step]
        references = [dataclasses.replace(tracking, seed=seed).reference() for seed in chunk]
        frequencies = np.array([r.frequencies for r in references])
        near = np.zeros(len(chunk), dtype=bool)
        w = 2 * np.pi * frequencies
        span = max(1, _CHUNK // len(chunk))  # the horizon in blocks of time steps, earliest first
        for start in range(min(first.values()), count, span):
            stop = min(count, start + span)
            for j, k in first.items():
                if k < stop:
                    t = np.arange(max(k, start), stop) * _DT
                    r = q0[j] + rate * t * np.sin(w[:, j, None] * t)
                    near |= np.any((r <= lower[j] + _SLACK) | (r >= upper[j] - _SLACK), axis=1)
            if near.all():  # nothing later can change what is checked
                break
        for seed, reference, close in zip(chunk, references, near):
            if not close:
                continue
            try:
                reference.check_limits(lower, upper, horizon, dt=_DT)
            except ValueError as exc:
                _refuse(source, f"{where}.reference_seeds: seed {seed}{on}: {exc}")


def load_spec(path, max_tasks: int | None = MAX_TASKS) -> SweepSpec:
    """Read and check the TOML spec file at ``path`` (:class:`SpecError` naming the file and key);
    a spec of more than ``max_tasks`` tasks (None: no limit) is refused."""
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
    except RecursionError:  # tomllib parses nested arrays and inline tables recursively
        raise SpecError(f"{path}: not a readable TOML file (arrays or tables nested too deeply)") from None
    except (OSError, ValueError) as exc:  # TOMLDecodeError; also bytes that are not UTF-8, integers of over 4300 digits
        raise SpecError(f"{path}: not a readable TOML file ({exc})") from None
    return parse_spec(data, str(path), path.stem, max_tasks, base=path.absolute().parent)
