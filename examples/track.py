"""The paper's tracking experiments (Section V-B/C) on the simulated KUKA iiwa14 in Drake.

Trains (or reuses from ./cache) SE and GIP GP models of the inverse dynamics, then runs
GP-FL, GP-FL-DCE and feed-forward + PD with each model, and the exact-model feedback
linearization, on the reference r_j(t) = q0_j + 0.165 t sin(2π F_j t), for 5 s at 1 kHz,
(1) with zero initial error and (2) with 0.1 rad (5.73°) on every joint. Prints one results
table, writes figures (PNG) and every metric (JSON) to --out.

    python examples/track.py
    python examples/track.py --kernels gip --controllers GP-FL --experiments initial_error
    python examples/track.py --exact-only          # only the true-model baseline, no training
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from gpfl_drake.analysis import first_exit_time, inertia_eigenvalue_range
from gpfl_drake.experiments import EXPERIMENTS, GP_CONTROLLERS, TrackingConfig, run_study
from gpfl_drake.metrics import tracking_metrics
from gpfl_drake.paper import PAPER_TRACKING
from gpfl_drake.pipeline import LearningConfig, load_or_collect, load_or_train
from gpfl_drake.plant import ExactInverseDynamics, joint_limits, make_controller_plant
from gpfl_drake.plotting import plot_tracking

DEG = 180.0 / np.pi


def say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def per_joint_table(name: str, m: dict) -> str:
    n = len(m["rms_error"])
    lines = [f"\n{name}", "| joint | RMS e [deg] | max |e| [deg] | max |e|, t > 1 s [deg] | peak |τ| [N·m] |", "|---|---|---|---|---|"]
    for j in range(n):
        late = m["max_error_after"][j]
        late = "–" if late is None else f"{late * DEG:.4f}"
        lines.append(f"| {j + 1} | {m['rms_error'][j] * DEG:.4f} | {m['max_error'][j] * DEG:.4f} | {late} | {m['peak_torque'][j]:.1f} |")
    return "\n".join(lines)


def summary_table(metrics: dict, realtime: dict) -> str:
    lines = ["| experiment | controller | failed (first t) | max |e|, t > 1 s [deg] (worst joint) | RMS e [deg] (mean over joints) | peak |τ| [N·m] | real-time factor | paper |",
             "|---|---|---|---|---|---|---|---|---|"]
    for experiment, runs in metrics.items():
        for name, m in runs.items():
            controller, _, kernel = name.partition(" (")
            kernel = kernel.rstrip(")").lower()
            paper = PAPER_TRACKING.get((experiment, controller, kernel), "baseline (eq. 4)" if name == "exact FL" else "not in the paper")
            failed = f"yes ({m['failure_time']:.3f} s)" if m["failed"] else "no"
            after = np.asarray(m["max_error_after"], dtype=float)
            late = f"{np.max(after) * DEG:.3f} (j{int(np.argmax(after)) + 1})" if np.all(np.isfinite(after)) else "– (horizon ≤ 1 s)"
            lines.append(
                f"| {experiment} | {name} | {failed} | {late} | "
                f"{np.mean(m['rms_error']) * DEG:.3f} | {max(m['peak_torque']):.0f} | {realtime[experiment][name]:.1f} | {paper} |"
            )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--kernels", nargs="+", default=["se", "gip"], choices=["se", "gip"])
    parser.add_argument("--controllers", nargs="+", default=list(GP_CONTROLLERS), choices=list(GP_CONTROLLERS))
    parser.add_argument("--experiments", nargs="+", default=list(EXPERIMENTS), choices=list(EXPERIMENTS))
    parser.add_argument("--exact-only", action="store_true", help="run only the exact-model baseline (no GP training)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the reference frequencies F_j ~ N(0.5, 1)")
    parser.add_argument("--duration", type=float, default=5.0, help="horizon [s]")
    parser.add_argument("--omega", type=float, default=100.0)
    parser.add_argument("--zeta", type=float, default=2.0)
    parser.add_argument("--train-seed", type=int, default=1)
    parser.add_argument("--test-seed", type=int, default=2)
    parser.add_argument("--train-amplitude", type=float, default=0.3,
                        help="largest excursion of the training reference from q0 [rad] (data coverage)")
    parser.add_argument("--data-duration", type=float, default=50.0, help="seconds of data per set (50 → 5,000 samples)")
    parser.add_argument("--subset", type=int, default=500, help="points for the hyperparameter search")
    parser.add_argument("--iterations", type=int, default=200, help="L-BFGS iterations")
    parser.add_argument("--cache", type=Path, default=Path("cache"), help="folder for data sets and model files")
    parser.add_argument("--no-cache", action="store_true", help="collect and train anew, write nothing to the cache")
    parser.add_argument("--out", type=Path, default=Path("out/track"))
    parser.add_argument("--meshcat", action="store_true", help="show the runs live in Meshcat (optional; never needed headless)")
    args = parser.parse_args(argv)

    start = time.perf_counter()
    try:  # every setting checked before any work: a bad value is a usage error, named
        base = TrackingConfig(duration=args.duration, seed=args.seed, omega=args.omega, zeta=args.zeta)
        base.reference().check_limits(*joint_limits(make_controller_plant(base.plant)), base.duration)
        learning = LearningConfig(train_seed=args.train_seed, test_seed=args.test_seed, amplitude=args.train_amplitude,
                                  duration=args.data_duration, subset_size=args.subset, max_iterations=args.iterations)
    except (TypeError, ValueError) as exc:
        parser.error(str(exc))
    say(f"reference frequencies F_j = {np.round(base.reference().frequencies, 3)} Hz (seed {args.seed})")
    models = {}
    if not args.exact_only:
        cache = None if args.no_cache else args.cache
        train = load_or_collect(learning, "train", cache)
        for kernel in args.kernels:
            models[kernel] = load_or_train(learning, kernel, train, cache)
    meshcat = None
    if args.meshcat:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
    say("simulating")
    results = run_study(models, args.controllers, args.experiments, base, progress=say, meshcat=meshcat)

    metrics = {e: {name: tracking_metrics(r.t, r.error, r.tau) for name, r in runs.items()} for e, runs in results.items()}
    diagnostics = {}
    if models:
        true_model = ExactInverseDynamics(make_controller_plant(base.plant))
        for experiment, runs in results.items():
            for name, r in runs.items():
                kernel = name.partition(" (")[2].rstrip(")").lower()
                if kernel not in models:
                    continue
                failure_time = metrics[experiment][name]["failure_time"]
                stop = len(r.t) if failure_time is None else int(np.searchsorted(r.t, failure_time))
                k = np.arange(0, max(stop, 1), 10)
                lo, _ = inertia_eigenvalue_range(models[kernel], true_model, r.q[k], r.v[k])
                X = models[kernel].posterior.X
                n = r.q.shape[1]
                low = np.flatnonzero(lo < 0.5)
                diagnostics.setdefault(experiment, {})[name] = {
                    "left_training_range_at": first_exit_time(r.t, r.q, r.v, models[kernel]),
                    "min_eig_Binv_Bhat_before_failure": float(lo.min()),
                    "first_time_min_eig_below_0.5": float(r.t[k[low[0]]]) if low.size else None,
                    "max_abs_q_minus_q0_until_failure": float(np.abs(r.q[:stop] - base.q0).max()),
                    "max_abs_v_until_failure": float(np.abs(r.v[:stop]).max()),
                    "train_max_abs_q_minus_q0": float(np.abs(X[:, :n] - base.q0).max()),
                    "train_max_abs_v": float(np.abs(X[:, n : 2 * n]).max()),
                }
    realtime = {e: {name: r.realtime_factor for name, r in runs.items()} for e, runs in results.items()}
    args.out.mkdir(parents=True, exist_ok=True)
    for experiment, runs in results.items():
        print(per_joint_table(f"exact-model FL, {experiment} (e0 = {EXPERIMENTS[experiment]} rad)", metrics[experiment]["exact FL"]))
        names = list(runs)
        plot_tracking([runs[k] for k in names], args.out / f"{experiment}_joints.png", "q", f"Joint trajectories, {experiment}")
        plot_tracking([runs[k] for k in names], args.out / f"{experiment}_torques.png", "tau", f"Joint torques, {experiment}")
        plot_tracking([runs[k] for k in names], args.out / f"{experiment}_errors.png", "error", f"Tracking errors, {experiment}")
        # The paper's figure selections: Fig. 3-4 (GP-FL SE, GP-FL GIP, GP-FL-DCE SE), Fig. 5 (exact, GP-FL GIP, GP-FL-DCE SE).
        fig_names = ["GP-FL (SE)", "GP-FL (GIP)", "GP-FL-DCE (SE)"] if experiment == "no_error" else ["exact FL", "GP-FL (GIP)", "GP-FL-DCE (SE)"]
        chosen = [runs[k] for k in fig_names if k in runs]
        if chosen:
            kind = ("q", "tau") if experiment == "no_error" else ("error",)
            for quantity in kind:
                plot_tracking(chosen, args.out / f"paper_{experiment}_{quantity}.png", quantity, f"As paper Fig. {'3' if quantity == 'q' else '4' if quantity == 'tau' else '5'}: {experiment}")
    print("\nResults (failure: |e| > 0.25 rad on any joint; real-time factor: simulated s per wall s)")
    print(summary_table(metrics, realtime))
    if diagnostics:
        print("\nDiagnostics (state leaves the training inputs' range; smallest eigenvalue of B⁻¹B̂ along the run, up to failure)")
        print("| experiment | run | left training range at [s] | min eig(B⁻¹B̂) | first eig < 0.5 at [s] | max |q − q0| [rad] (training) | max |q̇| [rad/s] (training) |")
        print("|---|---|---|---|---|---|---|")
        for experiment, runs in diagnostics.items():
            for name, d in runs.items():
                t_exit = "never" if d["left_training_range_at"] is None else f"{d['left_training_range_at']:.3f}"
                t_low = "never" if d["first_time_min_eig_below_0.5"] is None else f"{d['first_time_min_eig_below_0.5']:.2f}"
                print(f"| {experiment} | {name} | {t_exit} | {d['min_eig_Binv_Bhat_before_failure']:.3f} | {t_low} | "
                      f"{d['max_abs_q_minus_q0_until_failure']:.2f} ({d['train_max_abs_q_minus_q0']:.2f}) | "
                      f"{d['max_abs_v_until_failure']:.1f} ({d['train_max_abs_v']:.1f}) |")
    report = {"config": {"seed": args.seed, "duration": args.duration, "omega": args.omega, "zeta": args.zeta,
                         "frequencies": base.reference().frequencies.tolist()},
              "train_amplitude": args.train_amplitude, "metrics": metrics, "diagnostics": diagnostics, "realtime_factor": realtime, "seconds": time.perf_counter() - start}
    (args.out / "metrics.json").write_text(json.dumps(report, indent=2))
    print(f"\nwrote figures and {args.out / 'metrics.json'} in {report['seconds']:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
