"""A controller over LCM: one torque-only command per ``lcmt_iiwa_status``, paced by the statuses.

:class:`LcmController` runs any of the project's controller systems (a
:class:`~gpfl_drake.systems.ModelBasedController` or a :class:`~gpfl_drake.supervisor.Supervisor`)
with the paper's reference (:class:`~gpfl_drake.trajectories.PaperReference` in a
:class:`~gpfl_drake.systems.ReferenceSource`) in a diagram of its own, driven the way Drake's
``LcmDrivenLoop`` drives one: it waits on ``DrakeLcm.HandleSubscriptions``; for each fresh status it
advances a ``Simulator`` to the status time, sets the measured state, evaluates the torque and
publishes the command that answers the status (:mod:`gpfl_drake.lcm.messages` lists the fields).

- **Start.** Nothing is published before a first status, nor for ``start_delay`` seconds after it
  (drake-iiwa-driver aborts on a command within 0.25 s of its first status). The first status
  after that sets the reference's start from the arm's measured position ``q_m``: ``r(0) = q_m +
  e0`` (``e0`` the configured initial error, so the run starts with ``e(0) = e0``, as
  :func:`~gpfl_drake.experiments.run_tracking` does), never the robot's nominal ``q0`` (an arm
  elsewhere would be pulled to it at full gain). A reference that would leave the joint limits
  within the run is refused there, before any command (:class:`ValueError`); the controller is
  evaluated once there too, so that its first-call costs fall before the run. That status is not
  answered (the arm still holds, as its driver does before a first command); the next fresh
  status is the first answered one and its ``utime`` the reference's ``t = 0``.
- **Timing.** ``t = (utime − utime₀) · 1e-6``. The controller diagram's events up to ``t`` run with
  the previous status's state (a zero-order hold, as the plant's state is held over a step in the
  in-process diagram); the torque is evaluated at ``t`` with the new state. A plain
  :class:`~gpfl_drake.systems.ModelBasedController` has no state and no events: its context's time
  is set to ``t`` without a ``Simulator`` step. When statuses queue up
  (the controller fell behind), only the newest is answered and the others are counted as skipped;
  statuses that LCM itself dropped meanwhile show as jumps of ``utime`` (counted as ``gaps``).
- **Gravity.** When the arm compensates gravity itself (``arm_compensates_gravity``, as a KUKA in
  torque mode), the command is ``τ − ĝ_arm(q)``: ``ĝ_arm`` of the arm's model with its configured
  load (:class:`~gpfl_drake.lcm.arm.ArmGravity`), so that the joints get ``τ``.
- **Safety** (:mod:`gpfl_drake.lcm.safety`): ``τ`` is clipped to the robot's effort limits (the
  total joint torque, before ``ĝ_arm`` is taken off), and the saturated steps are counted with
  their times; a refused status is never answered; without a fresh status for ``watchdog``
  seconds the controller enters the safe mode (damping plus the model's gravity, ``ĝ(q) − D q̇``,
  or ``−D q̇`` when the arm compensates gravity; between statuses the velocity is unknown and the
  command is ``ĝ(q)`` at the last position, or zero), published once per status period; after
  ``stop_after`` seconds it stops publishing and the run ends. A controller input or torque
  outside its plausibility bounds (:class:`~gpfl_drake.systems.ImplausibleStateError`) also
  enters the safe mode. The safe mode is latched.
- **Record.** Per answered status: the state, the reference, the torque (total and commanded), the
  mode and the status-to-command latency (from the status's delivery to the return of
  ``Publish``). :meth:`LcmController.result` gives them as a :class:`ControllerRun`, whose
  :meth:`~ControllerRun.metrics` and :meth:`~ControllerRun.write` give ``metrics.json`` and figures.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from gpfl_drake.experiments import TrackingResult
from gpfl_drake.lcm.arm import ArmGravity, ArmLoad
from gpfl_drake.lcm.messages import COMMAND_CHANNEL, STATUS_CHANNEL, RefusedMessage, read_status, torque_command
from gpfl_drake.lcm.safety import RUNNING, SAFE, STOPPED, SafeMode, TorqueLimiter, Watchdog
from gpfl_drake.metrics import tracking_metrics
from gpfl_drake.plant import PlantOptions, joint_limits, make_controller_plant
from gpfl_drake.plotting import figure, plot_tracking, save
from gpfl_drake.supervisor import GravityCompensationPD
from gpfl_drake.systems import ImplausibleStateError, ModelBasedController, PlausibilityBounds, ReferenceSource
from gpfl_drake.trajectories import PaperReference
from gpfl_drake.validation import integer, real, real_vector

log = logging.getLogger(__name__)

#: The safe mode's name in the record (``mode`` −1).
SAFE_MODE = "safe mode"


@dataclass(frozen=True)
class ControllerSettings:
    """How an :class:`LcmController` runs.

    Attributes
    ----------
    duration : float or None
        Reference seconds to run [s]; None: until the statuses stop or the run is interrupted.
    initial_error : float or array_like [n]
        ``e0 = r(0) − q_m(0)`` [rad]: the reference starts this far from the measured position.
    seed : int
        Seed of the reference's frequencies (:meth:`~gpfl_drake.trajectories.PaperReference.from_seed`).
    amplitude_rate : float
        The reference's amplitude growth [rad/s]: ``r = r(0) + rate · t · sin(2πFt)`` (0.165, the
        paper's; a long run needs a smaller one to stay inside the joint and effort limits).
    start_delay : float
        [s] after the first status before the first command (≥ drake-iiwa-driver's 0.25 s start guard).
    watchdog : float
        [s] without a fresh status before the safe mode.
    stop_after : float
        [s] without a fresh status before publishing stops (longer than ``watchdog``).
    arm_compensates_gravity : bool
        Command ``τ − ĝ_arm(q)`` (True, as a KUKA in torque mode) or ``τ`` itself.
    load : ArmLoad
        The load configured on the arm (what its gravity compensation includes).
    safe_damping : float, array_like [n] or None
        ``D`` of the safe mode [N·m·s/rad]; None: the robot's collection ``kd``.
    """

    duration: float | None = None
    initial_error: object = 0.0
    seed: int = 0
    amplitude_rate: float = 0.165
    start_delay: float = 0.3
    watchdog: float = 0.02
    stop_after: float = 0.5
    arm_compensates_gravity: bool = True
    load: ArmLoad = field(default_factory=ArmLoad)
    safe_damping: object = None

    def __post_init__(self):
        put = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        if self.duration is not None:
            put("duration", real(self.duration, "ControllerSettings.duration", positive=True))
        if np.ndim(self.initial_error) == 0:
            put("initial_error", real(self.initial_error, "ControllerSettings.initial_error"))
        else:
            put("initial_error", tuple(real_vector(self.initial_error, "ControllerSettings.initial_error")))
        put("seed", integer(self.seed, "ControllerSettings.seed", minimum=0))
        put("amplitude_rate", real(self.amplitude_rate, "ControllerSettings.amplitude_rate", positive=True))
        put("start_delay", real(self.start_delay, "ControllerSettings.start_delay", nonnegative=True))
        Watchdog(self.watchdog, self.stop_after)  # 0 < watchdog < stop_after, refused by name
        if not isinstance(self.arm_compensates_gravity, bool):
            raise TypeError(f"ControllerSettings.arm_compensates_gravity must be a bool, got {self.arm_compensates_gravity!r}")
        if not isinstance(self.load, ArmLoad):
            raise TypeError(f"ControllerSettings.load must be a gpfl_drake.lcm.arm.ArmLoad, got {self.load!r}")


def gravity_pd_controller(model, options: PlantOptions = PlantOptions(), joint_names=None, plant_fingerprint=None,
                          name: str = "ĝ+PD") -> ModelBasedController:
    """The supervisor's model-light safe mode as a controller of its own: ``τ = ĝ(q) + Kp (r − q) +
    Kd (ṙ − q̇)`` (:class:`~gpfl_drake.supervisor.GravityCompensationPD`) at the robot's
    data-collection gains, with the robot's plausibility bounds."""
    facts = options.robot.facts
    return ModelBasedController(model, GravityCompensationPD(), facts.collection_kp, facts.collection_kd, joint_names=joint_names,
                                plant_fingerprint=plant_fingerprint, name=name, bounds=PlausibilityBounds.from_robot(options))


RT_RUNTIME = Path("/proc/sys/kernel/sched_rt_runtime_us")


def rt_runtime_us() -> int | None:
    """The kernel's real-time budget per second [µs] (−1: unthrottled), None where it cannot be read."""
    try:
        return int(RT_RUNTIME.read_text())
    except (OSError, ValueError):
        return None


def spin_refusal(policy: int, rt_runtime_us: int | None) -> str | None:
    """Why a spinning controller (``LcmController.run(spin=True)``) must not run under scheduling
    ``policy`` (``os.SCHED_*``) with real-time throttling ``rt_runtime_us`` (the value of
    ``/proc/sys/kernel/sched_rt_runtime_us``; −1: none; None: unknown), or None when it may."""
    if policy not in (os.SCHED_FIFO, os.SCHED_RR) or rt_runtime_us == -1:
        return None
    name = "SCHED_FIFO" if policy == os.SCHED_FIFO else "SCHED_RR"
    budget = "an unknown share" if rt_runtime_us is None else f"{rt_runtime_us / 1e4:g} % of each second"
    return (f"a spinning controller under {name} is throttled: Linux gives real-time tasks {budget} "
            f"({RT_RUNTIME}), then stops them, which trips the watchdog. Spin at normal priority, or set "
            f"{RT_RUNTIME} to -1 on a machine whose controller has a reserved core, or do not spin")


class _StartedReference:
    """The paper's reference, started at the run's first status (``evaluate`` before that is refused)."""

    def __init__(self, num_joints: int):
        self.num_joints = num_joints
        self.reference: PaperReference | None = None

    def start(self, q0, seed: int, amplitude_rate: float) -> PaperReference:
        self.reference = PaperReference.from_seed(q0, seed, amplitude_rate=amplitude_rate)
        return self.reference

    def evaluate(self, t):
        if self.reference is None:
            raise RuntimeError("the reference is evaluated before the run started (no status answered yet)")
        return self.reference.evaluate(t)


class _Record:
    """Rows of named float columns, in preallocated blocks (no per-row allocation, nothing copied
    while recording): :meth:`row` gives the row's index ``i`` and the blocks ``b`` by name, to be
    assigned in place (``b["x"][i] = x``)."""

    BLOCK = 4096

    def __init__(self, widths: dict):
        self._widths = widths
        self._blocks: list[dict] = []
        self._used = self.BLOCK

    def row(self) -> tuple[int, dict]:
        """The next row: its index in the current blocks, and those blocks by column name."""
        if self._used == self.BLOCK:
            self._blocks.append({name: np.zeros((self.BLOCK, w)) for name, w in self._widths.items()})
            self._used = 0
        self._used += 1
        return self._used - 1, self._blocks[-1]

    def arrays(self) -> dict:
        if not self._blocks:
            return {name: np.zeros((0, w)) for name, w in self._widths.items()}
        return {name: np.concatenate([b[name] for b in self._blocks[:-1]] + [self._blocks[-1][name][: self._used]])
                for name in self._widths}


@dataclass
class ControllerRun:
    """What one run of an :class:`LcmController` recorded; arrays per answered status.

    Attributes
    ----------
    result : TrackingResult
        ``t`` (status time − the first answered status's) and the measured ``q, v``, the reference,
        and ``tau``, the total joint torque commanded (with ``ĝ_arm`` when the arm adds it).
    tau_command : ndarray [T, n]
        The torques sent (``τ − ĝ_arm`` when the arm compensates gravity).
    latency : ndarray [T]
        [s] from the status's delivery to the command's publication.
    arrival : ndarray [T]
        The clock [s] at each status's delivery.
    mode : ndarray [T]
        The supervisor's mode index, 0 for a plain controller, −1 in the safe mode.
    counters : dict
        ``statuses`` received, ``answered``, ``skipped`` (a newer status was waiting), ``gaps``
        (statuses never received, from the jumps of ``utime`` after the start), ``before_start``
        (within the start delay), ``after_end``, ``refused`` by reason, ``safe_commands`` published
        without a status.
    saturation : dict
        :meth:`~gpfl_drake.lcm.safety.TorqueLimiter.summary`.
    watchdog : list of dict
        The watchdog's state changes (``clock`` seconds, ``state``, ``why``; ``t`` the run's time then).
    stopped : str or None
        Why the run ended before its duration (None: it reached it).
    """

    result: TrackingResult
    tau_command: np.ndarray
    latency: np.ndarray
    arrival: np.ndarray
    mode: np.ndarray
    counters: dict
    saturation: dict
    watchdog: list
    stopped: str | None
    joint_types: tuple
    settings: dict

    def latency_summary(self) -> dict:
        """Median, 99th percentile and max of the status-to-command latency [ms], and the count."""
        ms = self.latency * 1e3
        if not ms.size:
            return {"count": 0, "median_ms": None, "p99_ms": None, "max_ms": None}
        return {"count": int(ms.size), "median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
                "max_ms": float(ms.max())}

    def metrics(self, transient: float = 1.0) -> dict:
        """JSON-ready: the tracking metrics against the reference (:func:`~gpfl_drake.metrics.tracking_metrics`),
        the latencies, the safety counters and the settings."""
        r = self.result
        tracking = tracking_metrics(r.t, r.error, r.tau, transient=transient) if r.t.size else None
        safe = np.flatnonzero(self.mode < 0)
        return {"controller": r.label, "samples": int(r.t.size), "duration": float(r.t[-1]) if r.t.size else 0.0,
                "tracking": tracking, "latency": self.latency_summary(),
                "safety": {"saturation": self.saturation, "watchdog": self.watchdog, "refused": self.counters["refused"],
                           "safe_mode_from": float(r.t[safe[0]]) if safe.size else None, "stopped": self.stopped},
                "counters": self.counters, "settings": self.settings}

    def write(self, folder, figures: bool = True) -> Path:
        """Write ``metrics.json``, ``run.npz`` (the record's arrays by name: ``t, q, v, r, rd, rdd, tau,
        tau_command, latency, mode, arrival``) and, with ``figures``, the figures (positions, errors,
        torques, latency) to ``folder``; returns the path of ``metrics.json``."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / "metrics.json"
        path.write_text(json.dumps(self.metrics(), indent=2))
        r = self.result
        np.savez_compressed(folder / "run.npz", t=r.t, q=r.q, v=r.v, r=r.r, rd=r.rd, rdd=r.rdd, tau=r.tau,
                            tau_command=self.tau_command, latency=self.latency, mode=self.mode, arrival=self.arrival)
        if figures and self.result.t.size:
            for quantity in ("q", "error", "tau"):
                plot_tracking([self.result], folder / f"lcm_{quantity}.png", quantity, title=f"{self.result.label} over LCM",
                              joint_types=self.joint_types)
            fig, ax = figure(figsize=(8, 3))
            ax.plot(self.result.t, self.latency * 1e3, lw=0.6)
            ax.set_xlabel("t [s]")
            ax.set_ylabel("status → command [ms]")
            ax.set_title("status-to-command latency")
            ax.grid(alpha=0.3)
            save(fig, folder / "lcm_latency.png")
        return path


class LcmController:
    """A controller system driven by ``lcmt_iiwa_status`` over LCM (see the module docstring).

    Parameters
    ----------
    lcm : DrakeLcm
        The LCM instance.
    system : System
        A not-yet-used system with the ports of :class:`~gpfl_drake.systems.ModelBasedController`
        (``estimated_state``, ``desired_state``, ``desired_acceleration`` in,
        ``generalized_force`` out; a ``mode`` output is recorded when it has one).
    options : PlantOptions
        The robot (its joints, limits, effort limits and damping gains).
    settings : ControllerSettings
    gravity_model : InverseDynamicsModel, optional
        The model whose gravity ``ĝ(q) = f̂(q, 0, 0)`` the safe mode commands; default the system's ``model``.
    label, kernel : str, optional
        The run's name and kernel (as in :class:`~gpfl_drake.experiments.TrackingResult`).
    clock : callable
        Seconds of a monotonic clock (the start delay, the watchdog and the latencies run on it).
    say : callable
        Where status lines go (default the module's logger at INFO).
    """

    def __init__(self, lcm, system, options: PlantOptions = PlantOptions(), settings: ControllerSettings = ControllerSettings(),
                 gravity_model=None, label: str | None = None, kernel: str | None = None, clock=time.perf_counter, say=None):
        if not isinstance(options, PlantOptions):
            raise TypeError(f"options must be a gpfl_drake.plant.PlantOptions, got {options!r}")
        if not isinstance(settings, ControllerSettings):
            raise TypeError(f"settings must be a gpfl_drake.lcm.controller.ControllerSettings, got {settings!r}")
        self.options, self.settings = options, settings
        self._lcm, self._clock = lcm, clock
        self._say = say or log.info
        facts = options.robot.facts
        n = len(facts.joint_names)
        self.num_joints = n
        self._lower, self._upper = joint_limits(make_controller_plant(options))
        e0 = np.broadcast_to(np.asarray(settings.initial_error, dtype=float), (n,)) if np.ndim(settings.initial_error) == 0 \
            else real_vector(settings.initial_error, "ControllerSettings.initial_error", n)
        self._e0 = np.array(e0, dtype=float)
        self._limiter = TorqueLimiter(facts.effort_limits)
        self._watchdog = Watchdog(settings.watchdog, settings.stop_after)
        self._arm_gravity = ArmGravity(options, settings.load) if settings.arm_compensates_gravity else None
        model = gravity_model if gravity_model is not None else getattr(system, "model", None)
        if model is None and not settings.arm_compensates_gravity:
            raise ValueError("the safe mode needs a model's gravity: give gravity_model= (the system has no model)")
        damping = facts.collection_kd if settings.safe_damping is None else settings.safe_damping
        damping = np.broadcast_to(real_vector(damping, "ControllerSettings.safe_damping", n, allow_scalar=True), (n,))
        if settings.arm_compensates_gravity:
            self._safe = SafeMode(damping)
        else:
            evaluator, zero = model.evaluator(), np.zeros(n)
            self._safe = SafeMode(damping, lambda q: evaluator.inverse_dynamics(q, zero, zero))
        self._excursion()
        self._label = label or system.get_name()
        self._kernel = kernel
        self._build(system)
        self._inbox: list[tuple[float, bytes]] = []
        self._counters = {"statuses": 0, "answered": 0, "skipped": 0, "gaps": 0, "before_start": 0, "after_end": 0,
                          "refused": {}, "safe_commands": 0}
        self._record = _Record({"t": 1, "x": 2 * n, "xd": 2 * n, "rdd": n, "tau": n, "cmd": n, "latency": 1, "mode": 1, "arrival": 1})
        self._first_seen: float | None = None
        self._utime0: int | None = None
        self._prepared = False
        self._last = None  # the latest fresh Status
        self._last_utime: int | None = None
        self._last_arrival: float | None = None
        self._period_us = 1000
        self._min_step_us: int | None = None
        self._last_safe_publish = -math.inf
        self._safe_reason: str | None = None
        self.stopped: str | None = None
        self.finished = False
        lcm.Subscribe(STATUS_CHANNEL, self._on_status)

    def _build(self, system) -> None:
        n = self.num_joints
        builder = DiagramBuilder()
        builder.AddSystem(system)
        self._reference = _StartedReference(n)
        source = builder.AddSystem(ReferenceSource(self._reference))
        builder.Connect(source.GetOutputPort("desired_state"), system.GetInputPort("desired_state"))
        builder.Connect(source.GetOutputPort("desired_acceleration"), system.GetInputPort("desired_acceleration"))
        builder.ExportInput(system.GetInputPort("estimated_state"), "estimated_state")
        builder.ExportOutput(system.GetOutputPort("generalized_force"), "torque")
        builder.ExportOutput(source.GetOutputPort("desired_state"), "desired_state")
        builder.ExportOutput(source.GetOutputPort("desired_acceleration"), "desired_acceleration")
        self._has_mode = system.HasOutputPort("mode")
        if self._has_mode:
            builder.ExportOutput(system.GetOutputPort("mode"), "mode")
        self._diagram = builder.Build()
        self._diagram.set_name("controller over LCM")
        self._simulator = Simulator(self._diagram)
        self._context = self._simulator.get_mutable_context()
        # A stateless ModelBasedController beside the ReferenceSource declares no event: its time is
        # set directly; any other system (a Supervisor's updates, a user's) is advanced by the Simulator.
        self._has_events = not (isinstance(system, ModelBasedController) and self._context.num_total_states() == 0)
        self._state_port = self._diagram.GetInputPort("estimated_state")
        self._ports = {name: self._diagram.GetOutputPort(name) for name in ("torque", "desired_state", "desired_acceleration")}
        self._mode_port = self._diagram.GetOutputPort("mode") if self._has_mode else None

    # -- messages -------------------------------------------------------------------------------

    def _on_status(self, data: bytes) -> None:
        self._inbox.append((self._clock(), data))

    def _refuse(self, reason: str, what: str) -> None:
        refused = self._counters["refused"]
        refused[reason] = refused.get(reason, 0) + 1
        if refused[reason] in (1, 10, 100) or refused[reason] % 1000 == 0:
            self._say(f"refused status ({refused[reason]} so far for {reason}): {what}")

    @property
    def state(self) -> str:
        """The watchdog's state: ``waiting``, ``running``, ``safe`` or ``stopped``."""
        return self._watchdog.state

    @property
    def started(self) -> bool:
        return self._utime0 is not None

    def poll(self) -> bool:
        """Answer the statuses delivered since the last call (``lcm.HandleSubscriptions`` delivers
        them) and run the watchdog; False once the run has ended."""
        inbox, self._inbox = self._inbox, []
        newest = None
        for arrival, data in inbox:
            self._counters["statuses"] += 1
            try:
                status = read_status(data, self.num_joints)
            except RefusedMessage as exc:
                self._refuse(exc.reason, str(exc))
                continue
            if self._last_utime is not None and status.utime <= self._last_utime:
                self._refuse("not_fresh", f"status at utime {status.utime} after one at {self._last_utime}")
                continue
            if self._last_utime is not None:
                step = status.utime - self._last_utime
                self._min_step_us = step if self._min_step_us is None else min(self._min_step_us, step)
                self._period_us = min(max(self._min_step_us, 500), 10_000)
                if self.started:
                    self._counters["gaps"] += max(0, round(step / self._min_step_us) - 1)
            self._last_utime = status.utime
            self._last = status
            self._last_arrival = arrival
            if self.started:  # nothing is timed before the run starts
                self._watchdog.fresh(arrival)
            if newest is not None:
                self._counters["skipped"] += 1
            newest = (arrival, status)
        if newest is not None and not self.finished:
            self._answer(*newest)
        self._tick(self._clock())
        return not self.finished

    def _publish(self, utime: int, tau) -> None:
        self._lcm.Publish(COMMAND_CHANNEL, torque_command(utime, tau))

    def _tick(self, now: float) -> None:
        """The watchdog: the safe command without statuses, and the stop."""
        if self.finished:
            return
        if not self.started:
            if self._last_arrival is not None and now - self._last_arrival >= self.settings.stop_after:
                self._end(f"no status for {now - self._last_arrival:.3f} s before the run started: stopped waiting")
            return
        state = self._watchdog.update(now)
        if state == STOPPED:
            self._end(self._watchdog.events[-1]["why"] + ": stopped publishing")
        elif (state == SAFE and self._watchdog.silence(now) >= self._period_us * 1e-6
              and now - self._last_safe_publish >= self._period_us * 1e-6):  # no status to answer: the safe command on a timer
            elapsed = int(round(self._watchdog.silence(now) * 1e6))
            self._publish(self._last.utime + elapsed, self._limiter(self._t(self._last.utime), self._safe.torque(self._last.q)))
            self._last_safe_publish = now
            self._counters["safe_commands"] += 1
        self._note_state()

    def _note_state(self) -> None:
        events = self._watchdog.events
        for event in events:
            if "t" not in event:
                event["t"] = self._t(self._last.utime) if (self._last is not None and self.started) else None
                if event["state"] in (SAFE, STOPPED):
                    self._say(f"watchdog: {event['state']}: {event['why']}")

    def _t(self, utime: int) -> float:
        return (utime - self._utime0) * 1e-6

    def _excursion(self) -> None:
        """The reference's excursion ``r(t) − r(0)`` over the run (it does not depend on ``r(0)``): its
        least and greatest value per joint and when, on the grid of
        :meth:`~gpfl_drake.trajectories.PaperReference.check_limits`, computed before any status."""
        n, dt = self.num_joints, 1e-4
        horizon = self.settings.duration if self.settings.duration is not None else 60.0
        reference = PaperReference.from_seed(np.zeros(n), self.settings.seed, amplitude_rate=self.settings.amplitude_rate)
        count = int(np.floor(horizon / dt + 0.5)) + 1
        lo, hi = np.full(n, np.inf), np.full(n, -np.inf)
        t_lo, t_hi = np.zeros(n), np.zeros(n)
        for start in range(0, count, PaperReference.CHECK_CHUNK):
            t = np.arange(start, min(count, start + PaperReference.CHECK_CHUNK)) * dt
            d = reference.evaluate(t)[0]
            k_lo, k_hi = d.argmin(axis=0), d.argmax(axis=0)
            cols = np.arange(n)
            better_lo, better_hi = d[k_lo, cols] < lo, d[k_hi, cols] > hi
            lo = np.where(better_lo, d[k_lo, cols], lo)
            t_lo = np.where(better_lo, t[k_lo], t_lo)
            hi = np.where(better_hi, d[k_hi, cols], hi)
            t_hi = np.where(better_hi, t[k_hi], t_hi)
        self._envelope = (lo, t_lo, hi, t_hi, horizon, reference.frequencies)

    def _check_limits(self, q0) -> None:
        """Refuse (ValueError) a reference from ``q0`` that leaves the joint limits within the run."""
        lo, t_lo, hi, t_hi, horizon, frequencies = self._envelope
        for j in range(self.num_joints):
            for value, when, bad, limit in ((q0[j] + lo[j], t_lo[j], q0[j] + lo[j] < self._lower[j], self._lower[j]),
                                            (q0[j] + hi[j], t_hi[j], q0[j] + hi[j] > self._upper[j], self._upper[j])):
                if bad:
                    raise ValueError(f"the reference leaves the joint limits: from the measured start, joint {j + 1} reaches "
                                     f"{value:.4f} at t = {when:.4f} s, beyond its limit {limit:.4f} within the {horizon:g} s run "
                                     f"(F = {frequencies[j]:.3f} Hz); nothing was commanded. Move the arm, or choose another "
                                     "seed, a shorter duration or a smaller amplitude rate")

    def _prepare(self, status) -> None:
        """At the status after the start delay: the reference from its measured position, checked
        against the joint limits, and one evaluation of the controller (its first-call costs are
        paid here). Nothing is published; the next fresh status is the run's first (t = 0)."""
        q0 = status.q + self._e0
        self._check_limits(q0)  # ValueError before any command
        self._reference.start(q0, self.settings.seed, self.settings.amplitude_rate)
        self._state = self._state_port.FixValue(self._context, np.concatenate([status.q, status.v]))  # updated in place
        self._context.SetTime(0.0)
        self._simulator.Initialize()
        self._ports["torque"].Eval(self._context)
        self._prepared = True
        self._say(f"starting at utime {status.utime}: reference from the measured q = {np.round(status.q, 4).tolist()}"
                  + (f" + e0 = {np.round(self._e0, 4).tolist()}" if np.any(self._e0) else ""))

    def _answer(self, arrival: float, status) -> None:
        if not self.started:
            if self._first_seen is None:
                self._first_seen = arrival
            if arrival - self._first_seen < self.settings.start_delay:
                self._counters["before_start"] += 1
                return
            if not self._prepared:
                self._counters["before_start"] += 1
                self._prepare(status)
                return
            self._utime0 = status.utime
            self._watchdog.fresh(arrival)
        t = self._t(status.utime)
        duration = self.settings.duration
        if duration is not None and t > duration + 1e-9:
            self._counters["after_end"] += 1
            self._end(None)
            return
        x = status.x
        mode = 0
        if self._watchdog.state == RUNNING:
            try:
                if t > self._context.get_time():
                    if self._has_events:
                        self._simulator.AdvanceTo(t)  # events before t see the previous status's state
                    else:
                        self._context.SetTime(t)
                self._state.GetMutableData().get_mutable_value().SetFromVector(x)
                tau = self._ports["torque"].Eval(self._context)
                if self._mode_port is not None:
                    mode = int(self._mode_port.Eval(self._context)[0])
            except ImplausibleStateError as exc:
                self._watchdog.trip(self._clock(), f"the controller stopped: {exc}")
        if self._watchdog.state == SAFE:
            if t > self._context.get_time():
                self._context.SetTime(t)  # the reference's time, for the record
            tau = self._safe.torque(status.q, status.v)
            if self._arm_gravity is not None:
                tau = tau + self._arm_gravity(status.q)  # the total, as for the other modes
            mode = -1
        tau = self._limiter(t, tau)
        command = tau - self._arm_gravity(status.q) if self._arm_gravity is not None else tau
        self._publish(status.utime, command)
        latency = self._clock() - arrival
        self._counters["answered"] += 1
        i, row = self._record.row()  # the reference as the controller was given it (cached in the diagram's context)
        row["t"][i], row["latency"][i], row["mode"][i], row["arrival"][i] = t, latency, mode, arrival
        row["x"][i], row["tau"][i], row["cmd"][i] = x, tau, command
        row["xd"][i] = self._ports["desired_state"].Eval(self._context)
        row["rdd"][i] = self._ports["desired_acceleration"].Eval(self._context)
        if duration is not None and t >= duration - 1e-9:
            self._end(None)

    def _end(self, why: str | None) -> None:
        if not self.finished:
            self.finished = True
            self.stopped = why
            self._say(f"run ended: {why}" if why else "run ended: duration reached")

    # -- the loop -------------------------------------------------------------------------------

    def run(self, stop=lambda: False, spin: bool = False) -> "ControllerRun":
        """Answer statuses until the run ends (its duration, the watchdog's stop) or ``stop()`` is
        true; returns :meth:`result`.

        ``spin=False`` waits for a status blocked in ``HandleSubscriptions``, the core free for
        other work. ``spin=True`` polls LCM without blocking and keeps the core busy: a core that
        idles between statuses wakes up slower (deeper sleep states, a virtual CPU descheduled by
        its host, caches other work has filled), and each answer then costs more; spinning gives
        that time back at the price of a whole core (benchmarks/README.md measures both). A
        spinning process under SCHED_FIFO never yields, and Linux's real-time throttling
        (``/proc/sys/kernel/sched_rt_runtime_us``, 95 % of each second by default) then stops it for
        tens of milliseconds each second, which trips the watchdog: spin at normal priority, or on
        a reserved core with that throttling disabled (docs/robot.md).
        """
        if not isinstance(spin, bool):
            raise TypeError(f"spin must be a bool, got {spin!r}")
        if spin:
            why = spin_refusal(os.sched_getscheduler(0), rt_runtime_us())
            if why is not None:
                raise ValueError(why)
        while not self.finished and not stop():
            if spin:
                self._lcm.HandleSubscriptions(0)
                self.poll()
                continue
            deadline = self._watchdog.deadline()
            if self._watchdog.state == SAFE:
                timeout = 1
            elif deadline is None:
                timeout = 100
            else:
                timeout = max(1, math.ceil((deadline - self._clock()) * 1e3))
            self._lcm.HandleSubscriptions(timeout)
            self.poll()
        if not self.finished:
            self._end("interrupted")
        return self.result()

    def result(self) -> ControllerRun:
        """The run so far as a :class:`ControllerRun`."""
        n = self.num_joints
        rec = self._record.arrays()
        x, xd = rec["x"], rec["xd"]
        facts = self.options.robot.facts
        result = TrackingResult(controller=self._label, kernel=self._kernel, t=rec["t"][:, 0], q=x[:, :n], v=x[:, n:], r=xd[:, :n],
                                rd=xd[:, n:], rdd=rec["rdd"], tau=rec["tau"], joint_names=tuple(facts.joint_names), wall_time=0.0,
                                stopped=self.stopped)
        watchdog = [dict(e) for e in self._watchdog.events]
        settings = {"duration": self.settings.duration, "initial_error": np.asarray(self._e0).tolist(), "seed": self.settings.seed,
                    "amplitude_rate": self.settings.amplitude_rate,
                    "start_delay": self.settings.start_delay, "watchdog": self.settings.watchdog,
                    "stop_after": self.settings.stop_after, "arm_compensates_gravity": self.settings.arm_compensates_gravity,
                    "load": self.settings.load.to_dict(), "safe_damping": self._safe.damping.tolist(),
                    "robot": self.options.robot.name}
        return ControllerRun(result=result, tau_command=rec["cmd"], latency=rec["latency"][:, 0], arrival=rec["arrival"][:, 0],
                             mode=rec["mode"][:, 0].astype(int), counters=json.loads(json.dumps(self._counters)),
                             saturation=self._limiter.summary(), watchdog=watchdog, stopped=self.stopped,
                             joint_types=tuple(facts.joint_types), settings=settings)
