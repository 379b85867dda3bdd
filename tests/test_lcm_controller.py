"""The controller over LCM, in one process over memq: it tracks as the direct diagram (run_tracking)
does, its one cycle of delay behind a real arm is bounded, and its safety (start, refusals,
saturation, watchdog, safe mode) does what it says."""

import json

import numpy as np
import pytest
from drake import lcmt_iiwa_command
from pydrake.lcm import DrakeLcm

from gpfl_drake.app.controllers import exact_model_controller, gp_controller
from gpfl_drake.experiments import TrackingConfig, run_tracking
from gpfl_drake.lcm.controller import ControllerSettings, LcmController, gravity_pd_controller
from gpfl_drake.lcm.messages import COMMAND_CHANNEL, STATUS_CHANNEL
from gpfl_drake.lcm.sim_arm import DriverSettings, SimulatedArm
from gpfl_drake.plant import ExactInverseDynamics, PlantOptions
from helpers import N, NOMINAL_Q0, controller_torque
from test_lcm_messages import status

quiet = {"say": lambda line: None}


def controller_model_gravity(config, q):
    """ĝ(q) of the exact controller's model (the safe mode's gravity without the arm's)."""
    return exact_model_controller(config).model.components(q, np.zeros(N)).g


class Loop:
    """A simulated arm and an LCM controller on one memq bus, stepped in turn, on one clock (the
    arm's simulated time, or ``self.now`` once the arm stops)."""

    def __init__(self, url, system, config: TrackingConfig, delay=0, compensates=True, q0=None, **settings):
        self.lcm = DrakeLcm(url)
        self.now = None
        clock = lambda: self.arm.time if self.now is None else self.now  # noqa: E731
        start = config.q0 - config.initial_error if q0 is None else q0
        self.arm = SimulatedArm(self.lcm, config.plant, settings=DriverSettings(start_guard=0.0, command_delay=delay,
                                                                                gravity_compensation=compensates),
                                q0=start, duration=config.duration + 0.5, clock=clock, **quiet)
        settings.setdefault("start_delay", 0.0)
        self.controller = LcmController(self.lcm, system, config.plant, ControllerSettings(
            duration=config.duration, initial_error=config.initial_error, seed=config.seed, arm_compensates_gravity=compensates,
            **settings), clock=clock, **quiet)
        self.commands = []
        self.lcm.Subscribe(COMMAND_CHANNEL, lambda data: self.commands.append((clock(), lcmt_iiwa_command.decode(data))))

    def run(self, cycles=100_000):
        arm, lcm, controller = self.arm, self.lcm, self.controller
        for _ in range(cycles):
            arm.publish_status()
            lcm.HandleSubscriptions(0)
            controller.poll()
            lcm.HandleSubscriptions(0)
            arm.receive()
            if controller.finished:
                break
            arm.step()
        return controller.result()


def compare(run, direct):
    T = min(len(run.result.t), len(direct.t))
    assert T >= round(direct.t[-1] / 1e-3)
    np.testing.assert_allclose(run.result.t[:T], direct.t[:T], atol=1e-12)
    return np.abs(run.result.q[:T] - direct.q[:T]).max(axis=0)


@pytest.mark.parametrize("compensates", [True, False], ids=["arm compensates gravity", "torque alone"])
def test_exact_fl_over_lcm_tracks_as_the_direct_diagram(compensates):
    config = TrackingConfig(duration=0.3)
    direct = run_tracking(exact_model_controller(config), config)
    run = Loop(f"memq://exact_{compensates}", exact_model_controller(config), config, compensates=compensates).run()
    assert compare(run, direct).max() < 1e-9
    assert run.counters["answered"] == len(run.result.t) and run.saturation["saturated_steps"] == 0


def test_saturation_at_the_effort_limits_tracks_as_a_torque_limited_plant():
    """Experiment 2 commands thousands of N·m: clipped by the controller as a plant with enforced
    effort limits clips its actuation (Drake's own clamp is the reference)."""
    config = TrackingConfig(duration=0.2, initial_error=0.1, plant=PlantOptions(enforce_effort_limits=True))
    direct = run_tracking(exact_model_controller(config), config)
    run = Loop("memq://saturation", exact_model_controller(config), config).run()
    assert compare(run, direct).max() < 1e-9
    saturation = run.saturation
    assert saturation["saturated_steps"] > 10 and saturation["intervals"][0][0] == 0.0
    limits = np.array(saturation["limits"])
    assert np.all(np.abs(run.result.tau) <= limits) and np.abs(direct.tau).max() > 10 * limits.max()


def test_gp_fl_dce_over_lcm_tracks_as_the_direct_diagram(tiny_model):
    config = TrackingConfig(duration=0.1)
    direct = run_tracking(gp_controller(tiny_model, "GP-FL-DCE", config), config)
    run = Loop("memq://gp_dce", gp_controller(tiny_model, "GP-FL-DCE", config), config).run()
    assert compare(run, direct).max() < 1e-9


def test_one_cycle_of_delay_is_bounded_by_the_references_jerk():
    """Behind an arm that applies each command one cycle late (FRI), exact FL gets the torque of the
    previous state: an acceleration error of about dt · r⃛ on a loop of stiffness ω², so the
    tracking moves by at most about dt · max|r⃛| / ω² from the direct diagram's."""
    config = TrackingConfig(duration=0.5)
    direct = run_tracking(exact_model_controller(config), config)
    run = Loop("memq://delay", exact_model_controller(config), config, delay=1).run()
    difference = compare(run, direct).max()
    t = np.arange(0.0, config.duration, 1e-4)
    jerk = np.abs(np.diff(config.reference().evaluate(t)[2], axis=0)).max() / 1e-4
    bound = config.plant.time_step * jerk / config.omega**2
    assert 0.1 * bound < difference < 2 * bound


def test_nothing_is_commanded_before_the_start_delay_and_the_reference_starts_at_the_measured_arm():
    config = TrackingConfig(duration=0.05, initial_error=0.02)
    elsewhere = NOMINAL_Q0 + 0.1  # not the robot's q0
    loop = Loop("memq://start", exact_model_controller(config), config, q0=elsewhere, start_delay=0.03)
    run = loop.run()
    first = loop.commands[0]
    assert first[0] > 0.03 and first[1].utime == 31_000  # the status at 0.030 s prepares the start, 0.031 s is answered
    assert run.counters["before_start"] == 31
    np.testing.assert_allclose(run.result.r[0], elsewhere + 0.02, atol=1e-12)
    np.testing.assert_allclose(run.result.q[0], elsewhere, atol=1e-12)


def test_a_reference_that_leaves_the_joint_limits_is_refused_before_any_command():
    config = TrackingConfig(duration=5.0)
    near_limit = NOMINAL_Q0.copy()
    near_limit[1] = 2.0  # joint 2's limit is 2.094 rad
    loop = Loop("memq://limits", exact_model_controller(config), config, q0=near_limit)
    with pytest.raises(ValueError, match="the reference leaves the joint limits"):
        loop.run()
    assert loop.commands == []


def test_statuses_with_bad_fields_are_refused_and_never_answered():
    lcm = DrakeLcm("memq://refusals")
    config = TrackingConfig(duration=1.0)
    controller = LcmController(lcm, exact_model_controller(config), settings=ControllerSettings(duration=1.0, start_delay=0.0),
                               clock=lambda: 0.0, **quiet)
    answered = []
    lcm.Subscribe(COMMAND_CHANNEL, lambda data: answered.append(lcmt_iiwa_command.decode(data).utime))
    q0, v0 = list(NOMINAL_Q0), [0.0] * N
    good = lambda utime: status(utime, joint_position_measured=q0, joint_velocity_estimated=v0)  # noqa: E731
    sent = [good(0), good(1000), status(2000, joint_position_measured=[np.nan] * N), status(3000, n=N - 1),
            status(-1), good(1000), status(4000, joint_velocity_estimated=[np.inf] * N), b"junk", good(5000)]
    for data in sent:
        lcm.Publish(STATUS_CHANNEL, data)
        lcm.HandleSubscriptions(0)
        controller.poll()
    lcm.HandleSubscriptions(0)
    assert answered == [1000, 5000]  # 0 prepares the start
    assert controller.result().counters["refused"] == {"not_finite": 2, "joint_count": 1, "unsynchronized": 1, "not_fresh": 1,
                                                       "undecodable": 1}


@pytest.mark.parametrize("compensates", [True, False], ids=["arm compensates gravity", "torque alone"])
def test_without_statuses_the_watchdog_commands_the_safe_mode_then_stops(compensates):
    config = TrackingConfig(duration=1.0)
    loop = Loop(f"memq://watchdog_{compensates}", exact_model_controller(config), config, compensates=compensates,
                watchdog=0.02, stop_after=0.1)
    last_q = loop.run(cycles=50).result.q[-1]  # the last status's
    loop.now, controller = loop.arm.time, loop.controller
    before = len(loop.commands)
    for k in range(1, 200):  # the arm is gone: no statuses, only time passes
        loop.now += 1e-3
        controller.poll()
        loop.lcm.HandleSubscriptions(0)
        if controller.finished:
            break
    assert controller.state == "stopped" and "stopped publishing" in controller.stopped
    safe = [c for t, c in loop.commands[before:]]
    assert 70 <= len(safe) <= 82  # one per status period from 0.02 s to 0.1 s of silence
    expected = np.zeros(N) if compensates else controller_model_gravity(config, last_q)
    np.testing.assert_allclose(safe[-1].joint_torque, expected, atol=1e-9)
    events = [e["state"] for e in controller.result().watchdog]
    assert events == ["running", "safe", "stopped"]


def test_an_implausible_state_enters_the_safe_mode():
    lcm = DrakeLcm("memq://implausible")
    config = TrackingConfig(duration=1.0)
    controller = LcmController(lcm, exact_model_controller(config), settings=ControllerSettings(duration=1.0, start_delay=0.0),
                               clock=lambda: 0.0, **quiet)
    q0 = list(NOMINAL_Q0)
    for utime, v in ((0, 0.0), (1000, 0.0), (2000, 1e5)):  # 100,000 rad/s: finite, and beyond any robot
        lcm.Publish(STATUS_CHANNEL, status(utime, joint_position_measured=q0, joint_velocity_estimated=[v] * N))
        lcm.HandleSubscriptions(0)
        controller.poll()
    run = controller.result()
    assert run.mode.tolist() == [0, -1] and controller.state == "safe"
    assert "implausible" in run.watchdog[-1]["why"]
    np.testing.assert_allclose(np.abs(run.result.tau[-1]), run.saturation["limits"])  # −D q̇ (+ ĝ_arm), clipped


def test_the_supervisors_safe_mode_as_a_controller_is_gravity_plus_joint_pd(controller_plant, rng):
    model = ExactInverseDynamics(controller_plant)
    system = gravity_pd_controller(model)
    facts = PlantOptions().robot.facts
    q, v, r, rd, rdd = (rng.normal(0.0, 0.1, N) + (NOMINAL_Q0 if k in (0, 2) else 0) for k in range(5))
    expected = model.components(q, np.zeros(N)).g + facts.collection_kp * (r - q) + facts.collection_kd * (rd - v)
    np.testing.assert_allclose(controller_torque(system, q, v, r, rd, rdd), expected, rtol=1e-9)


def test_the_run_is_recorded_with_its_latencies_and_written(tmp_path):
    import time

    config = TrackingConfig(duration=0.05)
    loop = Loop("memq://record", exact_model_controller(config), config)
    loop.controller._clock = time.perf_counter  # real latencies
    run = loop.run()
    latency = run.latency_summary()
    assert latency["count"] == 51 and 0 < latency["median_ms"] <= latency["p99_ms"] <= latency["max_ms"]
    path = run.write(tmp_path, figures=False)  # the figures: tests/test_iiwa_lcm.py
    metrics = json.loads(path.read_text())
    assert metrics["tracking"]["failed"] is False and metrics["samples"] == 51
    assert metrics["safety"]["saturation"]["saturated_steps"] == 0 and metrics["safety"]["refused"] == {}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json", "run.npz"]
    assert np.load(tmp_path / "run.npz")["tau_command"].shape == (51, N)


def _statuses_while_running(lcm, count):
    """A ``stop`` callable for ``LcmController.run`` that publishes the next of ``count`` statuses
    (the arm at rest at the nominal q0, 1 ms apart) at each call, then stops the run."""
    calls = []

    def stop():
        calls.append(None)
        if len(calls) <= count:
            lcm.Publish(STATUS_CHANNEL, status(utime=1000 * len(calls), joint_position_measured=NOMINAL_Q0,
                                               joint_velocity_estimated=np.zeros(N)))
        return len(calls) > count + 1

    return stop


def _commands_of_a_run(spin):
    config = TrackingConfig(duration=1.0)
    lcm = DrakeLcm(f"memq://spin_{spin}")
    ticks = iter(np.arange(0, 100, 1e-4))
    controller = LcmController(lcm, exact_model_controller(config), config.plant,
                               ControllerSettings(duration=1.0, start_delay=0.0, watchdog=1.0, stop_after=2.0),
                               clock=lambda: float(next(ticks)), **quiet)
    commands = []
    lcm.Subscribe(COMMAND_CHANNEL, lambda data: commands.append(lcmt_iiwa_command.decode(data)))
    run = controller.run(stop=_statuses_while_running(lcm, 20), spin=spin)
    lcm.HandleSubscriptions(0)
    assert run.stopped == "interrupted" and run.counters["answered"] == 19  # the first status prepares the run
    assert [c.utime for c in commands] == [1000 * k for k in range(2, 21)]
    return np.array([c.joint_torque for c in commands])


def test_a_spinning_run_answers_as_a_blocking_one():
    """run(spin=True) polls LCM without blocking; it answers the same statuses with the same commands."""
    np.testing.assert_array_equal(_commands_of_a_run(spin=True), _commands_of_a_run(spin=False))


def test_spinning_under_throttled_real_time_scheduling_is_refused():
    import os

    from gpfl_drake.lcm.controller import spin_refusal

    assert spin_refusal(os.SCHED_OTHER, 950_000) is None
    assert spin_refusal(os.SCHED_FIFO, -1) is None  # throttling off: a reserved core's setting
    assert "95 % of each second" in spin_refusal(os.SCHED_FIFO, 950_000)
    assert "SCHED_RR" in spin_refusal(os.SCHED_RR, None) and "unknown" in spin_refusal(os.SCHED_RR, None)
    config = TrackingConfig(duration=0.01)
    controller = LcmController(DrakeLcm("memq://spin_bad"), exact_model_controller(config), config.plant,
                               ControllerSettings(duration=0.01), **quiet)
    with pytest.raises(TypeError, match="spin must be a bool"):
        controller.run(spin="yes")
