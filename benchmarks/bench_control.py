"""Control-step latency of the GP controllers inside the running 1 kHz simulation.

For each kernel (SE, GIP) and controller (GP-FL, GP-FL-DCE), the 5 s experiment is simulated
``--repeats`` times with the structured evaluator (gpfl_drake.fastpath). Every controller step is
timed inside the simulation, two ways:

- ``step``: the controller's own output computation (gpfl_drake.systems.ModelBasedController),
  after its input ports have been computed by the systems upstream (the reference source);
- ``step_with_inputs``: the same, plus that upstream computation (the reference trajectory
  evaluated in Python, ~20 µs).

Median and 99th percentile are over all steps of all repeats; the real-time factor of each 5 s run
is recorded (the table shows the median). In the same run, at states taken from the simulation,
the baselines are timed: the plain batched evaluation (model.predict / model.components_plain: one
kernel evaluation over the n + 2 query points) and, for SE, GPyTorch's prediction on the same
model (same X, α, hyperparameters). Also checks that the fast path reproduces the plain path's
torques.

    python benchmarks/bench_control.py                 # uses ./cache (trains if missing)
    python benchmarks/bench_control.py --repeats 1 --json /tmp/control.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from gpfl_drake.experiments import TrackingConfig, exact_model_controller, run_tracking
from gpfl_drake.paper.study import gp_controller
from gpfl_drake.paper.learning import LearningConfig, load_or_collect, load_or_train
from gpfl_drake.systems import ModelBasedController

from _machine import machine_record  # benchmarks/_machine.py (this directory is on sys.path)


class TimedController(ModelBasedController):
    """ModelBasedController that records the wall time of every output evaluation."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.samples = []  # the controller's own computation
        self.samples_with_inputs = []  # plus the upstream systems' computation of its inputs
        self.states = []

    def _CalcTorque(self, context, output):
        start = time.perf_counter()
        self._x.Eval(context), self._xd.Eval(context), self._ad.Eval(context)  # upstream systems compute (and cache) the inputs
        own = time.perf_counter()
        super()._CalcTorque(context, output)  # its own port reads are cache hits now
        end = time.perf_counter()
        self.samples.append(end - own)
        self.samples_with_inputs.append(end - start)
        if len(self.states) < 400 and len(self.samples) % 12 == 0:
            self.states.append((self._x.Eval(context).copy(), self._xd.Eval(context).copy(), self._ad.Eval(context).copy()))


def timed(system_factory, config, repeats: int = 1):
    """Run the experiment ``repeats`` times; ``(results, own-step samples, with-inputs samples, last system)``."""
    results, own, with_inputs = [], [], []
    for _ in range(repeats):
        system = system_factory()
        timed_system = TimedController(system.model, system.law, system._kp, system._kd, name=system.get_name())
        results.append(run_tracking(timed_system, config))
        own += timed_system.samples
        with_inputs += timed_system.samples_with_inputs
    return results, np.array(own), np.array(with_inputs), timed_system


def stats(samples) -> dict:
    s = np.asarray(samples) * 1e3
    return {"median_ms": float(np.median(s)), "p99_ms": float(np.percentile(s, 99)), "mean_ms": float(np.mean(s)), "count": int(s.size)}


def time_calls(fn, args_list, repeat: int = 3) -> dict:
    """Median etc. over ``repeat`` passes through ``args_list``, after one untimed warm-up pass."""
    for args in args_list:
        fn(*args)
    samples = []
    for _ in range(repeat):
        for args in args_list:
            start = time.perf_counter()
            fn(*args)
            samples.append(time.perf_counter() - start)
    return stats(samples)


def gpytorch_predictor(model):
    """A GPyTorch ExactGP (batched over joints) with the SE model's data and hyperparameters."""
    import gpytorch

    post = model.posterior
    X = torch.from_numpy(post.X)
    Y = torch.from_numpy(post.Y)
    J = Y.shape[0]
    k = post.kernel

    class Batched(gpytorch.models.ExactGP):
        def __init__(self, likelihood):
            super().__init__(X, Y, likelihood)
            self.mean_module = gpytorch.means.ZeroMean(batch_shape=torch.Size([J]))
            self.covar_module = gpytorch.kernels.ScaleKernel(
                gpytorch.kernels.RBFKernel(ard_num_dims=X.shape[1], batch_shape=torch.Size([J])), batch_shape=torch.Size([J]))

        def forward(self, x):
            return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))

    likelihood = gpytorch.likelihoods.GaussianLikelihood(batch_shape=torch.Size([J]), noise_constraint=gpytorch.constraints.GreaterThan(0.0))
    gp = Batched(likelihood).double()
    gp.covar_module.base_kernel.lengthscale = k.value("lengthscale").detach()[:, None, :]
    gp.covar_module.outputscale = k.value("variance").detach()
    likelihood.noise = torch.from_numpy(post.noise_var)[:, None]
    gp.eval()
    likelihood.eval()

    def predict(Xq):
        # Posterior mean only (what the controller needs); the prediction cache is built on the first call.
        with torch.no_grad(), gpytorch.settings.skip_posterior_variances(True), gpytorch.settings.max_cholesky_size(10**9), \
                gpytorch.settings.fast_computations(False, False, False):
            return gp(torch.from_numpy(Xq).expand(J, *Xq.shape)).mean

    return predict


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--kernels", nargs="+", default=["se", "gip"], choices=["se", "gip"])
    parser.add_argument("--cache", type=Path, default=Path("cache"))
    parser.add_argument("--duration", type=float, default=5.0)
    parser.add_argument("--repeats", type=int, default=3, help="5 s runs per controller (steps pooled; RTF median)")
    parser.add_argument("--numba-threads", type=int, default=None, help="numba.set_num_threads (default: numba's, the core count)")
    parser.add_argument("--baseline-calls", type=int, default=100, help="states at which the baselines are timed (3 passes each)")
    parser.add_argument("--json", type=Path, default=Path("benchmarks/results/control.json"))
    args = parser.parse_args(argv)

    config = TrackingConfig(duration=args.duration)
    learning = LearningConfig()
    train = load_or_collect(learning, "train", args.cache)
    import numba

    if args.numba_threads is not None:
        numba.set_num_threads(args.numba_threads)
    report = {"command": " ".join(["python"] + sys.argv), "machine_before": machine_record(),
              "torch_threads": torch.get_num_threads(), "numba_threads": numba.get_num_threads(), "N": len(train), "runs": []}
    rows = []
    report["repeats"] = args.repeats

    def run_entry(kernel, controller, factory):
        results, own, with_inputs, system = timed(factory, config, args.repeats)
        rtf = [r.realtime_factor for r in results]
        entry = {"kernel": kernel, "controller": controller, "step": stats(own), "step_with_inputs": stats(with_inputs),
                 "realtime_factor": float(np.median(rtf)), "realtime_factors": rtf}
        print(f"{kernel} {controller}: step median {entry['step']['median_ms']:.3f} ms, p99 {entry['step']['p99_ms']:.3f} ms, "
              f"with inputs {entry['step_with_inputs']['median_ms']:.3f} ms, RTF {entry['realtime_factor']:.2f}", file=sys.stderr)
        return entry, system

    entry, _ = run_entry("exact", "exact FL", lambda: exact_model_controller(config))
    report["runs"].append(entry)
    rows.append(entry)
    exact_median = entry["step"]["median_ms"]
    for kernel in args.kernels:
        model = load_or_train(learning, kernel, train, args.cache)
        model.evaluator()  # built (and its passes compiled) before timing
        report.setdefault("numba_threading_layer", numba.threading_layer())
        gpyt = gpytorch_predictor(model) if kernel == "se" else None
        for controller in ("GP-FL", "GP-FL-DCE"):
            entry, system = run_entry(kernel, controller, lambda: gp_controller(model, controller, config))
            entry["step_median_over_exact_fl"] = entry["step"]["median_ms"] / exact_median  # same run, same machine
            states = system.states[: args.baseline_calls]
            n = model.num_joints
            kp, kd = system._kp, system._kd
            queries = []
            for x, xd, rdd in states:
                q, v = x[:n], x[n:]
                a = rdd + kp * (xd[:n] - q) + kd * (xd[n:] - v)
                queries.append((q, v, a))
            if controller == "GP-FL":
                plain = time_calls(lambda q, v, a: model.predict(q, v, a), queries)
                fast = time_calls(lambda q, v, a: model.evaluator().inverse_dynamics(q, v, a), queries)
                diffs = [np.max(np.abs(model.evaluator().inverse_dynamics(*qq) - model.predict(*qq))) for qq in queries]
                gq = [(np.concatenate(qq)[None],) for qq in queries]
            else:
                plain = time_calls(lambda q, v, a: model.components_plain(q, v).torque(a), queries)
                fast = time_calls(lambda q, v, a: model.evaluator().components(q, v).torque(a), queries)
                diffs = [np.max(np.abs(model.evaluator().components(q, v).torque(a) - model.components_plain(q, v).torque(a))) for q, v, a in queries]
                from gpfl_drake.dynamics import component_queries

                gq = [(np.hstack(component_queries(q, v)),) for q, v, _ in queries]
            entry.update(fast_call=fast, plain_call=plain, max_abs_torque_difference_fast_vs_plain=float(np.max(diffs)))
            if gpyt is not None:
                gpyt(gq[0][0])  # builds GPyTorch's prediction cache (not timed)
                entry["gpytorch_call"] = time_calls(gpyt, gq)
                got = gpyt(gq[0][0]).numpy().T  # [M, J]
                want = model.predict(*queries[0]) if controller == "GP-FL" else model.posterior.mean(gq[0][0])
                entry["gpytorch_max_abs_difference"] = float(np.max(np.abs(got - np.atleast_2d(want))))
            report["runs"].append(entry)
            rows.append(entry)

    print("| kernel | controller | step median [ms] | step p99 [ms] | step / exact FL step | step with inputs, median [ms] | 5 s run, real-time factor | "
          "fast call median [ms] | plain batched [ms] | speed-up vs plain | GPyTorch [ms] | speed-up vs GPyTorch | max |Δτ| fast vs plain [N·m] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for e in rows:
        head = (f"| {e['kernel'].upper() if e['kernel'] != 'exact' else 'exact'} | {e['controller']} | {e['step']['median_ms']:.3f} | "
                f"{e['step']['p99_ms']:.3f} | {e.get('step_median_over_exact_fl', 1.0):.1f}× | {e['step_with_inputs']['median_ms']:.3f} | {e['realtime_factor']:.2f} | ")
        if e["kernel"] == "exact":
            print(head + "– | – | – | – | – | – |")
            continue
        g = e.get("gpytorch_call")
        print(head + f"{e['fast_call']['median_ms']:.3f} | {e['plain_call']['median_ms']:.3f} | {e['plain_call']['median_ms'] / e['fast_call']['median_ms']:.1f}× | "
              + (f"{g['median_ms']:.2f} | {g['median_ms'] / e['fast_call']['median_ms']:.0f}× | " if g else "– | – | ")
              + f"{e['max_abs_torque_difference_fast_vs_plain']:.1e} |")
    report["machine_after"] = machine_record()
    m0, m1 = report["machine_before"], report["machine_after"]
    print(f"\nmachine: {m0['cpu']}, {m0['cpu_count']} CPUs; speed probe {m0['speed_probe_ms']:.3f} ms before, "
          f"{m1['speed_probe_ms']:.3f} ms after (benchmarks/_machine.py; larger = slower or busier machine)")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=2))
    print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
