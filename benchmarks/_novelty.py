"""Timing of the novelty signal inside the running 1 kHz simulation (used by bench_novelty.py).

:func:`time_novelty_in_loop` runs the paper's experiment 1 with a GP controller and a
:class:`~gpfl_drake.supervisor.NoveltyMonitor` beside it, both evaluated at every step (a probe
passes the controller's torque on after pulling the monitor's output, as the supervisor's mode
switch does), and times each system's own computation, after the systems upstream have computed
its inputs: the controller's step, the monitor's step, and their sum per step. The ratio of the
medians is the same-run cost of the signal.

:func:`time_supervisor_runs` compares whole runs of the plain controller and of the
:class:`~gpfl_drake.supervisor.Supervisor` (alternating, same process): the wall time the
supervisor adds per step, its switching rule, Drake's update event and port plumbing included.
"""

from __future__ import annotations

import time

import numpy as np
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from gpfl_drake.experiments import run_tracking
from gpfl_drake.novelty import Hysteresis
from gpfl_drake.supervisor import Mode, NoveltyMonitor, Supervisor, default_modes
from gpfl_drake.systems import ModelBasedController


class TimedController(ModelBasedController):
    """ModelBasedController that records the wall time of its own output computation."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.samples = []

    def _CalcTorque(self, context, output):
        self._x.Eval(context), self._xd.Eval(context), self._ad.Eval(context)  # upstream first (cached)
        start = time.perf_counter()
        super()._CalcTorque(context, output)
        self.samples.append(time.perf_counter() - start)


class TimedMonitor(NoveltyMonitor):
    """NoveltyMonitor that records the wall time of its own output computation."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.samples = []

    def _CalcNovelty(self, context, output):
        self._x.Eval(context), self._xd.Eval(context), self._ad.Eval(context)
        start = time.perf_counter()
        super()._CalcNovelty(context, output)
        self.samples.append(time.perf_counter() - start)


class _Probe(LeafSystem):
    """Passes ``torque`` on as ``generalized_force`` after pulling ``novelty`` (so the monitor runs every step)."""

    def __init__(self, n: int):
        super().__init__()
        self._tau = self.DeclareVectorInputPort("torque", n)
        self._novelty = self.DeclareVectorInputPort("novelty", 2)
        self.DeclareVectorOutputPort("generalized_force", n, self._Calc)

    def _Calc(self, context, output):
        self._novelty.Eval(context)
        output.SetFromVector(self._tau.Eval(context))


def monitored_controller(model, law, kp, kd, scorer):
    """``(diagram, controller, monitor)``: a timed controller and a timed monitor on the same inputs."""
    builder = DiagramBuilder()
    controller = builder.AddSystem(TimedController(model, law, kp, kd))
    monitor = builder.AddSystem(TimedMonitor(scorer, kp, kd))
    probe = builder.AddSystem(_Probe(model.num_joints))
    builder.Connect(controller.GetOutputPort("generalized_force"), probe.GetInputPort("torque"))
    builder.Connect(monitor.GetOutputPort("novelty"), probe.GetInputPort("novelty"))
    for port in ("estimated_state", "desired_state", "desired_acceleration"):
        builder.ExportInput(controller.GetInputPort(port), port)
        builder.ConnectInput(port, monitor.GetInputPort(port))
    builder.ExportOutput(probe.GetOutputPort("generalized_force"), "generalized_force")
    diagram = builder.Build()
    diagram.set_name("monitored controller")
    return diagram, controller, monitor


def stats(samples) -> dict:
    s = np.asarray(samples) * 1e3
    return {"median_ms": float(np.median(s)), "p99_ms": float(np.percentile(s, 99)), "mean_ms": float(np.mean(s)), "count": int(s.size)}


def time_novelty_in_loop(model, law, config, scorer, repeats: int = 2) -> dict:
    """Per-step timings of the controller and the monitor in ``repeats`` runs of ``config``.

    Returns ``controller``, ``novelty`` and ``controller_plus_novelty`` (their per-step sum) stats,
    ``added_ms`` (median of the sum minus median of the controller), ``ratio`` (median of the sum
    over median of the controller), and the runs' real-time factors.
    """
    kp, kd = config.gains()
    own, nov, rtf = [], [], []
    for _ in range(repeats):
        diagram, controller, monitor = monitored_controller(model, law, kp, kd, scorer)
        result = run_tracking(diagram, config)
        own += controller.samples
        nov += monitor.samples
        rtf.append(result.realtime_factor)
    own, nov = np.array(own), np.array(nov)
    if own.size != nov.size:
        raise RuntimeError(f"the controller ran {own.size} steps and the monitor {nov.size}; they must run once per step each")
    both = own + nov
    return {"controller": stats(own), "novelty": stats(nov), "controller_plus_novelty": stats(both),
            "added_ms": float(np.median(both) - np.median(own)) * 1e3, "ratio": float(np.median(both) / np.median(own)),
            "realtime_factors": rtf}


def time_supervisor_runs(model, config, repeats: int = 2) -> dict:
    """Wall time per step [ms] of whole runs (alternating, same process) of plain GP-FL, of the
    supervisor held in GP-FL (thresholds out of reach: the supervision's own overhead) and of the
    default supervisor (which runs GP-FL-DCE with PD M̂ after its switch); ``added_ms`` is each
    one's median minus plain GP-FL's."""
    kp, kd = config.gains()
    modes = default_modes(model)
    held = [Mode(modes[0].name, modes[0].law, watch="fl", thresholds=Hysteresis(1e299, 1e300)), modes[1]]
    makers = {"plain GP-FL": lambda: ModelBasedController(model, "fl", kp, kd),
              "supervisor held in GP-FL": lambda: Supervisor(model, held, kp=kp, kd=kd, period=config.plant.time_step),
              "supervisor": lambda: Supervisor(model, modes, kp=kp, kd=kd, period=config.plant.time_step)}
    runs = {name: [] for name in makers}
    for _ in range(repeats):
        for name, make in makers.items():
            result = run_tracking(make(), config)
            runs[name].append(result.wall_time / len(result.t) * 1e3)
    base = float(np.median(runs["plain GP-FL"]))
    return {name: {"step_ms": float(np.median(r)), "added_ms": float(np.median(r)) - base, "runs_ms": r} for name, r in runs.items()}


def _timed(fn, args) -> float:
    start = time.perf_counter()
    fn(*args)
    return time.perf_counter() - start


def time_calls(fn, args_list, repeat: int = 3) -> dict:
    """Stats of single calls ``fn(*args)``, ``repeat`` times over ``args_list`` (after one warm-up call each)."""
    warm = [_timed(fn, args) for args in args_list]
    return stats([_timed(fn, args) for _ in range(repeat) for args in args_list]) | {"first_call_ms": warm[0] * 1e3}
