"""Status-to-command latency over Drake's iiwa LCM interface, in one process and in two.

- ``inproc``: the simulated arm (gpfl_drake.lcm.sim_arm) and the controller over LCM
  (gpfl_drake.lcm.controller) in one process on one ``memq://`` bus, in real time: the arm publishes
  a status every ``--status-period`` on its schedule, the controller answers it from the status's
  LCM handler, the arm applies the answer (drake-iiwa-driver's torque-only semantics, one cycle of
  delay). One thread: the arm's simulation step is in series with the controller's.
- ``twoproc``: examples/iiwa_lcm_robot.py and examples/iiwa_lcm_controller.py as two processes over
  UDP multicast inside a private network namespace (``unshare --net``, loopback only; skipped with
  its reason where that is not available); the controller waits for statuses blocked in LCM.
- ``twoproc-spin``: the same with ``examples/iiwa_lcm_controller.py --spin`` (it polls LCM without
  blocking, ``LcmController.run(spin=True)``). Under ``--fifo`` that needs the kernel's real-time
  throttling off (``/proc/sys/kernel/sched_rt_runtime_us`` = -1; the record says what it was), else
  the mode is skipped with the reason.
- ``parts``: where one status's time goes, without the arm: the controller's stages, each timed
  on its own, in the order the controller runs them, on a stream of statuses (the reference's
  states plus a small error): reading the status, the reference, the control law's model
  evaluation (the nominal and the residual GP separately), the torque limit, the arm's gravity
  model, encoding and publishing the command over ``memq://``; and the whole answer
  (``LcmController.poll``) on the same statuses. Statuses come at the status period's pace, the
  loop sleeping in between; ``parts-spin``: spinning in between. Medians, p99 and max [µs].

Tracking: each mode's worst joint's max |e| for t > 1 s (the controller's measured error) beside that
of the same controller and true robot in the LCM loop stepped in one process on simulated time
(``gpfl_drake.lcm.learning.run_in_process``: no latency, drake-iiwa-driver's one cycle of delay),
and their ratio.

Reported per mode: the controller's status-to-command time (from the status's delivery to the
return of ``Publish``: median, p99, max, how many over 0.5 ms and over one status period), and the
arm's counts: statuses answered in time, late answers, missed statuses, overruns (the simulation fell
behind its schedule), and the real-time factor. The controller is GP-FL-DCE with ``--residual FILE``
(a residual GP over the model file's model, e.g. the ``residual_gp.npz`` of examples/lcm_learning.py,
N ≈ 5,000), else exact FL.

    python benchmarks/bench_lcm.py --residual out/lcm_learning/residual_gp.npz --true-robot default --duration 10
    python benchmarks/bench_lcm.py --modes inproc --duration 5                   # exact FL, one process
    python benchmarks/bench_lcm.py --residual out/lcm_learning/residual_gp.npz --true-robot default --fifo 20   # real-time priority
    python benchmarks/bench_lcm.py --residual out/lcm_learning/residual_gp.npz --true-robot default --fifo 20 --json benchmarks/results/lcm.json
    python benchmarks/bench_lcm.py --modes parts parts-spin --residual out/lcm_learning/residual_gp.npz   # where the time goes
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pydrake.lcm import DrakeLcm

from _machine import machine_record  # benchmarks/_machine.py (this directory is on sys.path)
from gpfl_drake.app.threads import limited_threads
from gpfl_drake.experiments import TrackingConfig
from gpfl_drake.gp_model import GPInverseDynamics
from drake import lcmt_iiwa_status

from gpfl_drake.lcm.arm import ArmGravity
from gpfl_drake.lcm.controller import ControllerSettings, LcmController, rt_runtime_us, spin_refusal
from gpfl_drake.lcm.learning import fl_controller, nominal_model, run_in_process, steady_state_error
from gpfl_drake.lcm.messages import COMMAND_CHANNEL, STATUS_CHANNEL, read_status, torque_command
from gpfl_drake.lcm.safety import TorqueLimiter
from gpfl_drake.trajectories import PaperReference
from gpfl_drake.lcm.sim_arm import DriverSettings, SimulatedArm
from gpfl_drake.plant import PlantOptions
from gpfl_drake.residual import ResidualInverseDynamics
from gpfl_drake.sweep.scenarios import MISMATCH_SCENARIOS, scenario_world

ROOT = Path(__file__).resolve().parents[1]
URL = "udpm://239.255.76.67:7667?ttl=0"


def latency_stats(latency_s, period_s: float) -> dict:
    ms = np.asarray(latency_s, dtype=float) * 1e3
    if not ms.size:
        return {"count": 0}
    return {"count": int(ms.size), "median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
            "max_ms": float(ms.max()), "over_0.5ms": int(np.sum(ms > 0.5)), "over_period": int(np.sum(ms > period_s * 1e3))}


def controller_system(residual, config: TrackingConfig):
    nominal = nominal_model(config.plant)
    if residual is None:
        return fl_controller(nominal, "fl", config, "exact FL", nominal.fingerprint), "exact FL", None
    gp = GPInverseDynamics.load(residual, joint_names=nominal.joint_names)
    model = ResidualInverseDynamics(nominal, gp)
    return fl_controller(model, "fl_dce", config, "GP-FL-DCE", model.fingerprint or None), "GP-FL-DCE", f"{gp.kernel_name}, N = {len(gp.training_inputs)}"


def run_inproc(args, spin: bool = False) -> dict:
    """Arm and controller in this process, on one memq bus, in real time (see the module docstring)."""
    options = PlantOptions()
    config = TrackingConfig(duration=args.duration, omega=args.omega, plant=options)
    system, label, model = controller_system(args.residual, config)
    lcm = DrakeLcm("memq://bench_lcm")
    quiet = lambda line: None  # noqa: E731
    arm = SimulatedArm(lcm, options, scenario_world(args.true_robot), settings=DriverSettings(status_period=args.status_period), duration=args.duration + 1.0, say=quiet)
    controller = LcmController(lcm, system, options, ControllerSettings(duration=args.duration, amplitude_rate=args.amplitude_rate),
                               label=label, clock=time.monotonic, say=quiet)
    lcm.Subscribe(STATUS_CHANNEL, lambda data: controller.poll())  # answered from the status's handler, after the controller took it
    gc.collect()
    gc.freeze()
    try:
        report = arm.run(stop=lambda: controller.finished).summary()
    finally:
        gc.unfreeze()
    run = controller.result()
    tracking = steady_state_error(run.result.t, run.result.error)
    return {"controller": label, "model": model, "latency": latency_stats(run.latency, args.status_period), "tracking": tracking,
            "controller_counters": run.counters, "saturated_steps": run.saturation["saturated_steps"],
            "watchdog": [e["state"] for e in run.watchdog],
            "arm": {k: report[k] for k in ("statuses", "answered", "late", "missed", "overruns", "realtime_factor", "round_trip")}}


def _status_bytes(utime: int, q, v) -> bytes:
    msg = lcmt_iiwa_status()
    msg.utime, msg.num_joints = utime, len(q)
    msg.joint_position_measured, msg.joint_velocity_estimated = list(q), list(v)
    for name in ("joint_position_commanded", "joint_position_ipo", "joint_torque_measured", "joint_torque_commanded",
                 "joint_torque_external"):
        setattr(msg, name, [0.0] * len(q))
    return msg.encode()


def _sleep_until(deadline: float, clock, spin: bool) -> None:
    if spin:
        while clock() < deadline:
            pass
        return
    remaining = deadline - clock()
    if remaining > 0:
        time.sleep(remaining)


def run_parts(args, spin: bool = False) -> dict:
    """The controller's stages timed one by one on a stream of statuses (see the module docstring)."""
    options = PlantOptions()
    config = TrackingConfig(duration=args.duration, omega=args.omega, plant=options)
    facts = options.robot.facts
    n = len(facts.joint_names)
    count = int(round(args.duration / args.status_period))
    reference = PaperReference.from_seed(config.q0, config.seed, amplitude_rate=args.amplitude_rate)
    t = np.arange(count) * args.status_period
    r, rd, rdd = reference.evaluate(t)
    error = 1e-3 * np.sin(7.0 * t)[:, None]  # a small tracking error, as in a run
    statuses = [_status_bytes(1000 * k, r[k] - error[k], rd[k]) for k in range(count)]
    # The stages, each with objects of its own, as the controller composes them.
    system, label, model = controller_system(args.residual, config)
    evaluator = system.model.evaluator()
    parts = {"nominal": evaluator._a, "residual GP": evaluator._b} if args.residual else {"model": evaluator}
    kp, kd = config.gains()
    kp, kd = np.broadcast_to(kp, (n,)), np.broadcast_to(kd, (n,))
    limiter, gravity = TorqueLimiter(facts.effort_limits), ArmGravity(options)
    lcm = DrakeLcm("memq://bench_lcm_parts")
    times = {name: np.zeros(count) for name in ("read status", "reference", *parts, "torque limit", "arm gravity", "encode + publish")}
    clock = time.perf_counter
    period = args.status_period
    start = clock()
    for k, data in enumerate(statuses):
        _sleep_until(start + k * period, clock, spin)
        a = clock(); status = read_status(data, n); b = clock(); times["read status"][k] = b - a
        a = clock(); ref = reference.evaluate(k * args.status_period); b = clock(); times["reference"][k] = b - a
        a_k = ref[2] + kp * (ref[0] - status.q) + kd * (ref[1] - status.v)
        tau = 0.0
        for name, part in parts.items():
            a = clock(); tau = tau + part.components_torque(status.q, status.v, a_k); b = clock(); times[name][k] = b - a
        a = clock(); tau = limiter(k * args.status_period, tau); b = clock(); times["torque limit"][k] = b - a
        a = clock(); command = tau - gravity(status.q); b = clock(); times["arm gravity"][k] = b - a
        a = clock(); lcm.Publish(COMMAND_CHANNEL, torque_command(status.utime, command)); b = clock(); times["encode + publish"][k] = b - a
    # The whole answer on the same statuses: LcmController.poll on each, as delivered.
    controller = LcmController(lcm, fl_controller(system.model, "fl_dce" if args.residual else "fl", config, label),
                               options, ControllerSettings(duration=args.duration, amplitude_rate=args.amplitude_rate,
                                                           start_delay=0.0, watchdog=5.0, stop_after=10.0),
                               clock=clock, say=lambda line: None)  # statuses come as fast as answered: no watchdog here
    start = clock()
    for k, data in enumerate(statuses):
        _sleep_until(start + k * period, clock, spin)
        lcm.Publish(STATUS_CHANNEL, data)
        lcm.HandleSubscriptions(0)
        controller.poll()
    run = controller.result()
    whole = run.latency
    skip = min(count // 10, 1000)  # the first second: first-call costs
    us = lambda x: {"median_us": float(np.median(x[skip:]) * 1e6), "p99_us": float(np.percentile(x[skip:], 99) * 1e6),
                        "max_us": float(np.max(x[skip:]) * 1e6)}  # noqa: E731
    return {"controller": label, "model": model, "statuses": count, "parts": {name: us(x) for name, x in times.items()},
            "sum_of_medians_us": float(sum(np.median(x[skip:]) for x in times.values()) * 1e6),
            "answer": us(whole), "answer_counters": run.counters, "answer_safe_mode_steps": int(np.sum(run.mode < 0)),
            "answer_saturated_steps": run.saturation["saturated_steps"]}


def reference_tracking(args) -> dict:
    """The steady-state error of the LCM loop on simulated time (no latency) with the same
    controller, true robot, reference and duration."""
    options = PlantOptions()
    config = TrackingConfig(duration=args.duration, omega=args.omega, plant=options)
    system, label, _ = controller_system(args.residual, config)
    run = run_in_process(system, config, scenario_world(args.true_robot), amplitude_rate=args.amplitude_rate, label=label)
    r = run.run.result
    return {"controller": label, **steady_state_error(r.t, r.error), "true_state_deg": run.steady_state()["error_deg"]}


def _namespace_reason() -> str | None:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return "needs unshare and ip (util-linux, iproute2)"
    done = subprocess.run(["unshare", "--net", "ip", "link", "set", "lo", "up"], capture_output=True, text=True, timeout=10)
    return None if done.returncode == 0 else f"unshare --net is not permitted here: {done.stderr.strip()}"


def run_twoproc(args, spin: bool = False) -> dict:
    """The two example processes in a private network namespace."""
    reason = _namespace_reason()
    if reason is not None:
        return {"skipped": reason}
    py = sys.executable
    with tempfile.TemporaryDirectory() as tmp:
        model = f"--controller GP-FL-DCE --residual {args.residual}" if args.residual else "--controller 'exact FL'"
        rt = f"chrt -f {args.fifo} " if args.fifo else ""
        robot = (f"{rt}{py} examples/iiwa_lcm_robot.py --lcm-url '{URL}' --true-robot {args.true_robot} --status-period {args.status_period} --duration {args.duration + 5} "
                 f"--report {tmp}/robot.json --quiet > {tmp}/robot.log 2>&1 & ROBOT=$!;")
        controller = (f"{rt}{py} examples/iiwa_lcm_controller.py --lcm-url '{URL}' {model} --duration {args.duration} --omega {args.omega} "
                      f"--amplitude-rate {args.amplitude_rate} --out {tmp}/out --quiet{' --spin' if spin else ''} > {tmp}/controller.log 2>&1;")
        script = (f"ip link set lo up; ip route add 224.0.0.0/4 dev lo; {robot} trap 'kill -TERM $ROBOT 2>/dev/null' EXIT; "
                  f"{controller} sleep 0.3; kill -TERM $ROBOT; wait $ROBOT")
        done = subprocess.run(["unshare", "--net", "bash", "-c", script], cwd=ROOT, capture_output=True, text=True,
                              timeout=args.duration * 4 + 120)
        logs = "\n".join(p.read_text()[-2000:] for p in sorted(Path(tmp).glob("*.log")))
        if not (Path(tmp) / "out" / "metrics.json").is_file():
            return {"failed": f"rc {done.returncode}: {done.stderr[-2000:]}\n{logs}"}
        metrics = json.loads((Path(tmp) / "out" / "metrics.json").read_text())
        report = json.loads((Path(tmp) / "robot.json").read_text())
        recorded = np.load(Path(tmp) / "out" / "run.npz") if (Path(tmp) / "out" / "run.npz").is_file() else None
        latency = recorded["latency"] if recorded is not None else None
        tracking = steady_state_error(recorded["t"], recorded["r"] - recorded["q"]) if recorded is not None else None
    out = {"controller": metrics["controller"], "latency": metrics["latency"], "tracking": tracking, "controller_counters": metrics["counters"],
           "saturated_steps": metrics["safety"]["saturation"]["saturated_steps"],
           "arm": {k: report[k] for k in ("statuses", "answered", "late", "missed", "overruns", "realtime_factor", "round_trip")}}
    if latency is not None:
        out["latency"] = latency_stats(latency, args.status_period)
    return out


MODES = {"inproc": run_inproc, "twoproc": run_twoproc, "twoproc-spin": run_twoproc, "parts": run_parts, "parts-spin": run_parts}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--modes", nargs="+", default=list(MODES), choices=list(MODES),
                   help="-spin: the controller polls for statuses without blocking (LcmController.run(spin=True)); "
                        "with --fifo it needs the kernel's real-time throttling off (/proc/sys/kernel/sched_rt_runtime_us = -1), "
                        "else it is skipped with the reason")
    p.add_argument("--residual", type=Path, default=None, help="a residual GP model file (GP-FL-DCE); default: exact FL")
    p.add_argument("--true-robot", default="none", choices=MISMATCH_SCENARIOS,
                   help="the simulated arm: the model file's robot (none) or a mismatch scenario's (the one the --residual was learned on)")
    p.add_argument("--duration", type=float, default=10.0, help="reference seconds per run")
    p.add_argument("--status-period", type=float, default=1e-3)
    p.add_argument("--omega", type=float, default=10.0, help="ω of the controller (the learning loop's evaluation gain)")
    p.add_argument("--amplitude-rate", type=float, default=0.025,
                   help="small, so that a long run stays inside the joint and effort limits (10 s at 0.025: the learning loop's 5 s at 0.05)")
    p.add_argument("--fifo", type=int, default=0, metavar="PRIORITY",
                   help="run under SCHED_FIFO at this priority (chrt -f; the two processes, or this one), 0: default scheduling")
    p.add_argument("--json", type=Path, default=None, help="write the record here")
    args = p.parse_args(argv)
    record = {"command": "python " + " ".join([os.path.relpath(__file__)] + (argv if argv is not None else sys.argv[1:])),
              "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k != "json"},
              "machine": machine_record(), "load_average": list(os.getloadavg()), "sched_rt_runtime_us": rt_runtime_us()}
    if args.fifo:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.fifo))
    with limited_threads(1):
        if any(m in ("inproc", "twoproc", "twoproc-spin") for m in args.modes):
            start = time.perf_counter()
            record["reference_tracking"] = reference_tracking(args)
            record["reference_tracking"]["wall_s"] = time.perf_counter() - start
            print(f"reference: {record['reference_tracking']['controller']} in the LCM loop on simulated time: "
                  f"{record['reference_tracking']['error_deg']:.3f} deg (joint {record['reference_tracking']['joint']})")
        for mode in args.modes:
            start = time.perf_counter()
            spin = mode.endswith("-spin")
            why = spin_refusal(os.sched_getscheduler(0), rt_runtime_us()) if spin else None
            if why is not None:
                record[mode] = {"skipped": why}
            else:
                record[mode] = MODES[mode](args, spin)
            record[mode]["wall_s"] = time.perf_counter() - start
            entry = record[mode]
            if "skipped" in entry:
                print(f"{mode}: skipped: {entry['skipped']}")
            elif mode.startswith("parts"):
                print(f"parts: {entry['controller']}: " + ", ".join(f"{name} {p['median_us']:.1f} µs (p99 {p['p99_us']:.1f})"
                                                                    for name, p in entry["parts"].items())
                      + f"; sum of medians {entry['sum_of_medians_us']:.1f} µs; the whole answer {entry['answer']['median_us']:.1f} µs "
                        f"(p99 {entry['answer']['p99_us']:.1f})")
            elif "latency" in entry:
                lat, arm = entry["latency"], entry["arm"]
                if entry.get("tracking") and "reference_tracking" in record:
                    entry["tracking"]["ratio_to_reference"] = entry["tracking"]["error_deg"] / record["reference_tracking"]["error_deg"]
                print(f"{mode}: {entry['controller']}: status → command median {lat['median_ms']:.3f} ms, p99 {lat['p99_ms']:.3f} ms, "
                      f"max {lat['max_ms']:.3f} ms, {lat.get('over_0.5ms', '?')} over 0.5 ms of {lat['count']}; arm: "
                      f"{arm['answered']} of {arm['statuses']} answered in time, {arm['late']} late, {arm['missed']} missed, "
                      f"{arm['overruns']} overruns, real-time factor {arm['realtime_factor']:.3f}"
                      + (f"; tracking {entry['tracking']['error_deg']:.3f} deg, {entry['tracking'].get('ratio_to_reference', float('nan')):.2f}× "
                         "the simulated-time loop's" if entry.get("tracking") else ""))
            else:
                print(f"{mode}: {entry}")
    record["load_average_after"] = list(os.getloadavg())
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(record, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
