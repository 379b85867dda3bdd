"""Model accuracy of Section V-A: collect training and test data on the simulated iiwa, train SE
and GIP GP models by marginal likelihood, and print the nMSE table next to the paper's.

    python examples/learn.py                 # uses/creates the cache in ./cache
    python examples/learn.py --no-cache --out out/learn
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from gpfl_drake.paper import PAPER_NMSE
from gpfl_drake.pipeline import LearningConfig, evaluate_model, load_or_collect, load_or_train
from gpfl_drake.plotting import error_boxplot


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--kernels", nargs="+", default=["se", "gip"], choices=["se", "gip"])
    parser.add_argument("--train-seed", type=int, default=1)
    parser.add_argument("--test-seed", type=int, default=2)
    parser.add_argument("--data-duration", type=float, default=50.0, help="seconds of data per set (50 → 5,000 samples)")
    parser.add_argument("--subset", type=int, default=500, help="points for the hyperparameter search")
    parser.add_argument("--iterations", type=int, default=200, help="L-BFGS iterations")
    parser.add_argument("--train-amplitude", type=float, default=0.3, help="largest excursion of the data references from q0 [rad]")
    parser.add_argument("--noise", type=float, default=0.0, help="torque measurement noise std [N·m]")
    parser.add_argument("--no-friction", action="store_true", help="GIP without the viscous-friction term")
    parser.add_argument("--cache", type=Path, default=Path("cache"))
    parser.add_argument("--no-cache", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("out/learn"))
    args = parser.parse_args(argv)

    try:  # every setting checked before any work: a bad value is a usage error, named
        config = LearningConfig(train_seed=args.train_seed, test_seed=args.test_seed, subset_size=args.subset,
                                max_iterations=args.iterations, torque_noise_std=args.noise, amplitude=args.train_amplitude,
                                duration=args.data_duration,
                                friction=not args.no_friction)
    except (TypeError, ValueError) as exc:
        parser.error(str(exc))
    cache = None if args.no_cache else args.cache
    start = time.perf_counter()
    train = load_or_collect(config, "train", cache)
    test = load_or_collect(config, "test", cache)
    rows, errors, report = [], {}, {"config": repr(config), "models": {}}
    for kernel in args.kernels:
        model = load_or_train(config, kernel, train, cache)
        ev = evaluate_model(model, test)
        errors[kernel.upper()] = ev["abs_error"]
        report["models"][kernel] = {"nmse_percent": ev["nmse"].tolist(), "paper_nmse_percent": list(PAPER_NMSE[kernel]),
                                    "train_seconds": model.info.get("train_seconds"), "iterations": model.info.get("iterations")}
        rows.append((kernel.upper() + " (ours)", ev["nmse"]))
        rows.append((kernel.upper() + " (paper)", PAPER_NMSE[kernel]))
    n = train.num_joints
    print("\nnMSE [%] on the test set")
    print("| model | " + " | ".join(f"τ{j + 1}" for j in range(n)) + " |")
    print("|---|" + "---|" * n)
    for name, values in rows:
        print(f"| {name} | " + " | ".join(f"{v:.4f}" if "ours" in name else f"{v:.2f}" for v in values) + " |")
    report["seconds"] = time.perf_counter() - start
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "nmse.json").write_text(json.dumps(report, indent=2))
    fig = error_boxplot(errors, args.out / "abs_errors_boxplot.png")
    print(f"\nwrote {args.out / 'nmse.json'} and {fig} ({report['seconds']:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
