"""Control budget of the model-mismatch study's chosen controller: its step time against exact FL and the paper's GP controllers, in one run.

The chosen controller (:data:`gpfl_drake.mismatch.ablation.CHOSEN`: URDF + GP residual, trained on
the default mismatch scenario, from ``--mismatch-cache`` or trained there) is timed inside the
running 5 s simulation exactly as ``bench_control.py`` times the paper's controllers (its
``TimedController``, ``phases`` and statistics, imported): median, p99, p99.9, maximum and the steps
over 1 ms, each GP controller's runs alternating with exact-FL runs whose pooled median is its
ratio's reference (the machine's speed drifts within a benchmark; ``bench_control.step_ratio``). The paper's GP-FL-DCE (SE, GIP) come from the
paper's learning cache (``--cache``), as in ``bench_control.py``. The runs simulate the nominal iiwa
(a controller's step costs the same whichever plant it drives).

    python benchmarks/bench_mismatch.py                      # writes benchmarks/results/mismatch_control.json
    python benchmarks/bench_mismatch.py --repeats 1 --json /tmp/mismatch_control.json
    python benchmarks/bench_mismatch.py --paper-search 250 20   # paper models with a shorter search, where none is cached

``--residual FILE [FILE ...]`` times GP-FL-DCE with the residual GP of each model file instead (for
instance the episodic loop's final models, ``cache/episodes/*/model-4.npz``), each against exact FL in
the same run; ``--load K`` runs each controller again while K busy processes compete (``bench_control.py``'s).

    python benchmarks/bench_mismatch.py --residual cache/episodes/*/model-4.npz --load 1 --json benchmarks/results/episodes_control.json

``--model FILE [FILE ...]`` times GP-FL-DCE with each model file's model itself (any kernel: SE, GIP
or LIP, for instance the LIP study's ``cache/lip_study/model-lip-*.npz``) on the nominal robot, each
against exact FL in the same run.

    python benchmarks/bench_mismatch.py --model cache/lip_study/model-*.npz --load 1 --repeats 1 --json benchmarks/results/lip_control.json

A paper model's step time depends on its kernel and its N, not on its hyperparameters' values:
``--paper-search SUBSET ITERATIONS`` trains (and caches) the paper's kernels on the paper's
training set with a shorter hyperparameter search (recorded in the JSON).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numba
import torch
from _machine import machine_record  # benchmarks/_machine.py (this directory is on sys.path)
from bench_control import DEADLINE_MS, phase, phases, step_ratio  # benchmarks/bench_control.py: the same timing

from gpfl_drake.app.controllers import exact_model_controller, gp_controller
from gpfl_drake.app.learning import LearningConfig, load_or_collect, load_or_train
from gpfl_drake.app.threads import limited_threads
from gpfl_drake.experiments import TrackingConfig
from gpfl_drake.mismatch.ablation import CHOSEN, Cache
from gpfl_drake.gp_model import GPInverseDynamics
from gpfl_drake.mismatch.options import default_robot
from gpfl_drake.mismatch.world import nominal_model
from gpfl_drake.residual import ResidualInverseDynamics
from gpfl_drake.systems import ModelBasedController, PlausibilityBounds


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cache", type=Path, default=Path("cache"), help="the paper's learning cache (bench_control.py's)")
    parser.add_argument("--mismatch-cache", type=Path, default=Path("cache/mismatch"), help="examples/mismatch.py --ablation's cache")
    parser.add_argument("--paper-search", type=int, nargs=2, default=None, metavar=("SUBSET", "ITERATIONS"),
                        help="hyperparameter search of the paper's models (default: LearningConfig's)")
    parser.add_argument("--residual", type=Path, nargs="+", default=None, metavar="FILE",
                        help="time GP-FL-DCE with these residual GP model files instead of the chosen and paper models")
    parser.add_argument("--model", type=Path, nargs="+", default=None, metavar="FILE",
                        help="time GP-FL-DCE with the model of each of these model files (any kernel) instead")
    parser.add_argument("--load", type=int, default=0, metavar="K", help="also run every controller while K busy processes compete")
    parser.add_argument("--repeats", type=int, default=3, help="5 s runs per controller (steps pooled)")
    parser.add_argument("--json", type=Path, default=Path("benchmarks/results/mismatch_control.json"))
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.load < 0:
        parser.error("--repeats must be >= 1 and --load >= 0")
    config = TrackingConfig(duration=5.0)
    kp, kd = config.gains()
    learning = LearningConfig()
    if args.residual and args.model:
        parser.error("give --residual or --model, not both")
    if args.model:
        factories = {}
        for path in args.model:
            try:
                model = GPInverseDynamics.load(path)
            except (OSError, ValueError) as exc:
                parser.error(f"--model {path}: {exc}")
            factories[f"GP-FL-DCE ({model.kernel_name.upper()}), N = {len(model.training_inputs)}"] = (
                lambda m=model: ModelBasedController(m, "fl_dce", kp, kd, name="model", bounds=PlausibilityBounds.from_robot(config.plant)))
    elif args.residual:
        factories = {}
        for path in args.residual:
            try:
                model = ResidualInverseDynamics(nominal_model(config.plant), GPInverseDynamics.load(path))
            except (OSError, ValueError) as exc:
                parser.error(f"--residual {path}: {exc}")
            factories[f"GP-FL-DCE (GIP residual), N = {len(model.residual.posterior.X)}"] = (
                lambda m=model: ModelBasedController(m, "fl_dce", kp, kd, name="residual", bounds=PlausibilityBounds.from_robot(config.plant)))
    else:
        with limited_threads(1):  # training, if a model is missing, on one thread (as the study)
            chosen, _ = Cache(args.mismatch_cache).model(CHOSEN, default_robot())
            if args.paper_search:
                learning = replace(learning, subset_size=args.paper_search[0], max_iterations=args.paper_search[1])
            train = load_or_collect(learning, "train", args.cache)
            paper = {kernel: load_or_train(learning, kernel, train, args.cache) for kernel in ("se", "gip")}
        factories = {f"{CHOSEN.label}, chosen (N = {len(chosen.residual.posterior.X)})":
                     lambda: ModelBasedController(chosen, CHOSEN.law, kp, kd, name="chosen",
                                                  bounds=PlausibilityBounds.from_robot(config.plant))}
        for kernel, model in paper.items():
            factories[f"paper GP-FL-DCE ({kernel.upper()}, N = {len(train)})"] = lambda m=model: gp_controller(m, "GP-FL-DCE", config)
    for factory in factories.values():
        factory().model.evaluator()  # compiled before timing
    exact = lambda: exact_model_controller(config)  # noqa: E731
    report = {"command": " ".join(["python"] + sys.argv), "machine_before": machine_record(), "torch_threads": torch.get_num_threads(),
              "numba_threads": numba.get_num_threads(), "repeats": args.repeats, "deadline_ms": DEADLINE_MS,
              "runs": []}
    if args.model:
        report["model_files"] = [str(path) for path in args.model]
    elif args.residual:
        report["residual_files"] = [str(path) for path in args.residual]
    else:
        report["chosen"] = {"variant": CHOSEN.name, "label": CHOSEN.label}
        report["paper_search"] = {"subset_size": learning.subset_size, "max_iterations": learning.max_iterations}
    report["busy_processes"] = args.load
    limit_s = 60.0 + 30.0 * args.repeats * 5.0
    for load in [0] + ([args.load] if args.load else []):
        record, _ = phase(exact, config, args.repeats, load, limit_s)
        report["runs"].append({"controller": "exact FL", "busy_processes": load, **record})
        for name, factory in factories.items():
            (reference, _), (record, _) = phases([exact, factory], config, args.repeats, load, limit_s)  # exact, GP, exact, GP, ...
            record.update(step_ratio(record, reference))
            report["runs"].append({"controller": name, "busy_processes": load, **record})
            st = record["step"]
            print(f"{name}, {load} busy: median {st['median_ms']:.3f} ms, p99 {st['p99_ms']:.3f}, {st['over_1ms']} over 1 ms", file=sys.stderr)
    report["machine_after"] = machine_record()
    print("| controller | busy processes | step median [ms] | p99 [ms] | p99.9 [ms] | max [ms] | steps > 1 ms | median / exact FL (same run) |")
    print("|---|---|---|---|---|---|---|---|")
    for run in report["runs"]:
        st = run["step"]
        print(f"| {run['controller']} | {run['busy_processes']} | {st['median_ms']:.3f} | {st['p99_ms']:.3f} | {st['p999_ms']:.3f} | "
              f"{st['max_ms']:.2f} | {st['over_1ms']} of {st['count']} | {run.get('step_median_over_exact_fl', 1.0):.1f}× |")
    m0, m1 = report["machine_before"], report["machine_after"]
    print(f"\nmachine: {m0['cpu']}, load average {m0['load_average'][0]:.2f} before, {m1['load_average'][0]:.2f} after; "
          f"speed probe {m0['speed_probe_ms']:.3f} / {m1['speed_probe_ms']:.3f} ms")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=2))
    print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
