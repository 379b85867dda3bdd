"""Sweep tasks: one run of one controller (with one model) in one experiment on one reference seed.

:func:`expand` turns a :class:`~gpfl_drake.sweep.spec.SweepSpec` into its tasks; a task's id is a
hash of its full configuration and the library version, so the same spec always gives the same
ids and a task finished once is never run again. :func:`run_task` is what a worker runs: it loads
the task's model from the cache file named by the parent (never trains), simulates, and returns
the task's row; an exception in the task is returned as a row with its error, never raised.

Settings that do not change a run are left out of its configuration, so that runs that would be
the same are one task: the exact-model baseline has no model (no kernel, no training settings),
and feed-forward + PD runs on its own fixed gains (:func:`~gpfl_drake.app.controllers.ff_pd_gains`),
so ω and ζ are ``None`` for it.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import os
import socket
import threading
import time
import traceback
from dataclasses import asdict, dataclass, replace
from functools import cached_property

import numpy as np

from gpfl_drake import __version__
from gpfl_drake.app.controllers import EXACT, EXPERIMENTS, GP_CONTROLLERS, exact_model_controller, gp_controller
from gpfl_drake.app.learning import LearningConfig
from gpfl_drake.app.threads import limited_threads
from gpfl_drake.experiments import TrackingConfig, run_tracking
from gpfl_drake.metrics import tracking_metrics
from gpfl_drake.plant import ExactInverseDynamics, PlantOptions, make_controller_plant
from gpfl_drake.sweep.models import kernel_compilations, load_model
from gpfl_drake.sweep.scenarios import scenario_world
from gpfl_drake.sweep.spec import SweepSpec

DEG = 180.0 / np.pi


@dataclass(frozen=True)
class Task:
    """The full configuration of one run.

    ``controller`` is ``"exact FL"`` or a name of :data:`~gpfl_drake.app.controllers.GP_CONTROLLERS`;
    ``kernel`` and ``learning`` name the model (None for the exact baseline); ``omega`` and
    ``zeta`` the gains (None for FF-PD's fixed gains); ``transient`` where the steady state begins [s];
    ``plant`` the robot and its modelling options (the learning configuration's too).
    """

    experiment: str
    controller: str
    kernel: str | None
    reference_seed: int
    omega: float | None
    zeta: float | None
    mismatch: str
    duration: float
    transient: float
    plant: PlantOptions
    learning: LearningConfig | None

    @cached_property
    def _config_json(self) -> str:
        config = asdict(self)
        if self.learning is not None:  # only the learning settings that make this task's model
            config["learning"] = {k: v for k, v in config["learning"].items() if k not in self.learning.fields_not_of(self.kernel)}
        return json.dumps(config, sort_keys=True)

    def config(self) -> dict:
        """The configuration as plain JSON values (what the id hashes and the row records); a new dict each call."""
        return json.loads(self._config_json)

    @cached_property
    def task_id(self) -> str:
        text = json.dumps({"config": self.config(), "version": __version__}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @property
    def label(self) -> str:
        """``"GP-FL (SE)"``, or ``"exact FL"``."""
        return f"{self.controller} ({self.kernel.upper()})" if self.kernel else self.controller

    def tracking_config(self) -> TrackingConfig:
        """The tracking configuration of the run (the robot it simulates: :func:`~gpfl_drake.sweep.scenarios.scenario_world`)."""
        gains = {k: v for k, v in (("omega", self.omega), ("zeta", self.zeta)) if v is not None}
        return TrackingConfig(duration=self.duration, initial_error=EXPERIMENTS[self.experiment], seed=self.reference_seed,
                              plant=self.plant, **gains)


def expand(spec: SweepSpec) -> list[Task]:
    """Every task of ``spec``, in a fixed order, each once (grids that overlap share their tasks).

    A task's plant is the spec's ``[plant]`` options on its robot, and its model's and run's
    configurations those of that robot (:meth:`~gpfl_drake.sweep.spec.SweepSpec.learning_config`,
    :meth:`~gpfl_drake.sweep.spec.SweepSpec.tracking_config`): the robot is in every task's
    configuration (the description's fields), hence in its id and its model's cache key."""
    tasks, seen = [], set()
    for grid in spec.grids:
        for robot in grid.robots:
            base, tracking = spec.learning_config(robot), spec.tracking_config(robot)
            models = []
            for seed, amplitude, noise, kernel in itertools.product(grid.train_seeds, grid.amplitudes, grid.torque_noise, grid.kernels):
                models.append((kernel, replace(base, train_seed=seed, amplitude=amplitude, torque_noise_std=noise)))
            for experiment, mismatch, omega, ref, controller in itertools.product(
                    grid.experiments, grid.mismatch, grid.omegas, grid.reference_seeds, grid.controllers):
                gains = (None, None) if GP_CONTROLLERS.get(controller) == "ff_pd" else (omega, tracking.zeta)
                for kernel, learning in ([(None, None)] if controller == EXACT else models):
                    task = Task(experiment, controller, kernel, ref, *gains, mismatch, tracking.duration, spec.transient,
                                tracking.plant, learning)
                    if task.task_id not in seen:
                        seen.add(task.task_id)
                        tasks.append(task)
    return tasks


_local = threading.local()


def _exact(options: PlantOptions) -> ExactInverseDynamics:
    """The true model of ``options``' plant, one per thread and plant options (it holds a context)."""
    models = _local.__dict__.setdefault("exact", {})
    if options not in models:
        models[options] = ExactInverseDynamics(make_controller_plant(options))
    return models[options]


def _finite(values):
    """Floats with non-finite entries as None (JSON has no NaN or infinity)."""
    return [float(v) if v is not None and np.isfinite(v) else None for v in values]


def row_metrics(result, transient: float) -> dict:
    """A row's metrics from a :class:`~gpfl_drake.experiments.TrackingResult` (errors in degrees)."""
    m = tracking_metrics(result.t, result.error, result.tau, transient=transient)
    late = np.array([np.inf if v is None else v for v in m["max_error_after"]], dtype=float)
    late = np.where(np.isfinite(late), late, np.inf)
    worst = int(np.argmax(late))
    return {
        "failed": m["failed"],
        "failure_time": m["failure_time"],
        "max_error_after_deg": _finite(late * DEG),
        "worst_max_error_after_deg": _finite([late[worst] * DEG])[0],
        "worst_joint": worst + 1,
        "rms_error_deg": _finite(np.asarray(m["rms_error"]) * DEG),
        "peak_torque": _finite(m["peak_torque"]),
        "max_peak_torque": _finite([np.max(m["peak_torque"])])[0],
        "failure_bound": m["failure_bound"],
        "transient": transient,
    }


def run_task(task: Task, model_path: str | None, threads: int | None = None) -> dict:
    """Run ``task`` and return its row (see :mod:`gpfl_drake.sweep.results`); never raises an ``Exception``.

    ``model_path`` is the cache file of the task's model (None for the exact baseline); ``threads``
    the numba, torch and BLAS threads of this run (:func:`~gpfl_drake.app.threads.limited_threads`; None: leave them).
    """
    start = time.perf_counter()
    compiled = kernel_compilations()
    row = {"task_id": task.task_id, "config": task.config(), "label": task.label, "version": __version__,
           "model_key": None, "plant_fingerprint": None, "status": "ok", "metrics": None, "error": None}
    run = {"worker": f"{socket.gethostname()}:{os.getpid()}", "threads": threads}
    threads_held = contextlib.nullcontext() if threads is None else limited_threads(int(threads))
    try:
        with threads_held:
            exact = _exact(task.plant)
            row["plant_fingerprint"] = exact.fingerprint
            nominal = task.tracking_config()
            world = scenario_world(task.mismatch)
            if task.controller == EXACT:
                controller = exact_model_controller(nominal, model=exact)
            else:
                row["model_key"] = task.learning.model_key(task.kernel, exact.fingerprint)
                model = load_model(model_path, exact.fingerprint)
                controller = gp_controller(model, task.controller, nominal, exact.joint_names, exact.fingerprint)
            result = run_tracking(controller, nominal, label=task.controller, kernel=task.kernel, world=world)
            row["metrics"] = row_metrics(result, task.transient)
            run.update(simulation_seconds=result.wall_time, realtime_factor=result.realtime_factor)
    except Exception as exc:  # recorded in the row; the sweep goes on
        row.update(status="error", metrics=None,
                   error={"type": type(exc).__name__, "message": str(exc),
                          "traceback": "".join(traceback.format_exception(exc)[-3:])[-2000:]})
    run.update(seconds=time.perf_counter() - start, kernel_compilations=kernel_compilations() - compiled)
    row["run"] = run
    return row
