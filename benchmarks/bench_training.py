"""Benchmark: one marginal-likelihood evaluation (value + gradient) of the 7-joint SE model.

Compares ``gpfl_drake.gp.negative_log_marginal_likelihood`` (the objective that
``gpfl_drake.gp.fit_hyperparameters`` evaluates once per L-BFGS step) with GPyTorch's ``ExactGP`` +
``ExactMarginalLogLikelihood``, batched over the 7 joints, float64, Cholesky forced in GPyTorch.
Both start from identical hyperparameters (those of ``make_kernel("se", ...)`` and the noise
initialization of ``train_inverse_dynamics``), so both do the same mathematical work; the script
checks that the two negative log likelihoods and their gradients (w.r.t. the positive
hyperparameter values) agree.

Timings are wall-clock seconds of one evaluation: forward (the value) + backward (the gradient
w.r.t. all hyperparameters). One warm-up evaluation per method and size is excluded; the timed
evaluations alternate between the two methods. Medians, minima and maxima are reported.

    python benchmarks/bench_training.py                       # N = 1000, 2000; 5 iterations
    python benchmarks/bench_training.py --sizes 500 1000 --iterations 3 --threads 1
    python benchmarks/bench_training.py --data path/to/dataset.npz --json /tmp/training.json
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import gpytorch
import numpy as np
import torch
from _machine import cpu_name  # benchmarks/_machine.py (this directory is on sys.path)

from gpfl_drake.gp import negative_log_marginal_likelihood
from gpfl_drake.gp_model import make_kernel

DTYPE = torch.float64
JOINT_TYPES = ("revolute",) * 7
NOISE_INIT = 1e-3  # noise variance init relative to mean(y^2), as in gp_model.train_inverse_dynamics
NOISE_FLOOR = 1e-8  # TrainingOptions.noise_floor default
DEFAULT_JSON = Path(__file__).resolve().parent / "results" / "training.json"


def say(msg: str) -> None:
    print(msg, flush=True)


# -- data ----------------------------------------------------------------------------------------
def load_data(path: str | None) -> tuple[np.ndarray, np.ndarray, dict]:
    """``X [N, 21]``, ``Y [7, N]`` (float64) and a description of where they came from."""
    if path is None:
        from gpfl_drake.collection import CollectionConfig, collect_dataset

        start = time.perf_counter()
        ds = collect_dataset(CollectionConfig(seed=1, amplitude=0.3, limit_margin=0.2), progress=False)
        seconds = time.perf_counter() - start
        say(f"collected {len(ds)} samples with collect_dataset(CollectionConfig(seed=1, amplitude=0.3, limit_margin=0.2)) in {seconds:.1f} s")
        return ds.X, ds.tau.T.copy(), {"source": "collect_dataset(CollectionConfig(seed=1, amplitude=0.3, limit_margin=0.2))", "samples": len(ds), "seconds": seconds}
    with np.load(path, allow_pickle=False) as z:
        files = set(z.files)
        if {"q", "v", "vdot", "tau"} <= files:  # a gpfl_drake data set
            from gpfl_drake.data import InverseDynamicsDataset

            ds = InverseDynamicsDataset.load(path)
            X, Y = ds.X, ds.tau.T.copy()
        elif {"X", "Y"} <= files:  # a model file or plain arrays
            X, Y = np.asarray(z["X"], dtype=float), np.asarray(z["Y"], dtype=float)
            if Y.shape[0] == X.shape[0] and Y.shape[1] != X.shape[0]:
                Y = Y.T
        else:
            raise SystemExit(f"{path}: expected a gpfl_drake data set (q, v, vdot, tau) or arrays X [N, 21], Y [7, N]; found {sorted(files)}")
    if X.ndim != 2 or X.shape[1] != 21 or Y.shape != (7, X.shape[0]):
        raise SystemExit(f"{path}: need X [N, 21] and Y [7, N], got X {X.shape}, Y {Y.shape}")
    say(f"loaded {X.shape[0]} samples from {path}")
    return np.ascontiguousarray(X, dtype=float), np.ascontiguousarray(Y, dtype=float), {"source": str(path), "samples": int(X.shape[0])}


# -- the two implementations ---------------------------------------------------------------------
class Ours:
    """gpfl_drake: kernel from ``make_kernel("se", ...)``, noise as in ``gp._Objective``."""

    name = "gpfl_drake"

    def __init__(self, X: np.ndarray, Y: np.ndarray):
        self.X = torch.as_tensor(X, dtype=DTYPE)
        self.Y = torch.as_tensor(Y, dtype=DTYPE)
        self.kernel = make_kernel("se", JOINT_TYPES, X, Y).requires_grad_(True)
        y2 = (self.Y * self.Y).mean(-1)
        self.floor = NOISE_FLOOR * y2
        noise0 = NOISE_INIT * y2
        self.raw_noise = torch.log(noise0 - self.floor).requires_grad_(True)
        self.params = list(self.kernel.named_parameters().values()) + [self.raw_noise]

    @property
    def lengthscale(self) -> torch.Tensor:  # [7, 21]
        return self.kernel.value("lengthscale").detach()

    @property
    def variance(self) -> torch.Tensor:  # [7]
        return self.kernel.value("variance").detach()

    @property
    def noise(self) -> torch.Tensor:  # [7]
        return (torch.exp(self.raw_noise) + self.floor).detach()

    def evaluate(self):
        """(forward s, backward s, Σ_j −log p_j, gradients w.r.t. the raw parameters)."""
        t0 = time.perf_counter()
        noise_var = torch.exp(self.raw_noise) + self.floor
        nll = negative_log_marginal_likelihood(self.kernel, self.X, self.Y, noise_var)
        loss = nll.sum()
        t1 = time.perf_counter()
        grads = torch.autograd.grad(loss, self.params)
        t2 = time.perf_counter()
        return t1 - t0, t2 - t1, loss.item(), grads

    def value_gradients(self, grads) -> dict[str, torch.Tensor]:
        """d(Σ −log p)/d(positive value): raw = log(value) (noise: log(value − floor))."""
        g_ell, g_var, g_noise = grads
        return {
            "lengthscale": g_ell / self.lengthscale,
            "outputscale": g_var / self.variance,
            "noise": g_noise / (self.noise - self.floor),
        }


class _BatchSE(gpytorch.models.ExactGP):
    def __init__(self, X, Y, likelihood, J):
        super().__init__(X, Y, likelihood)
        batch = torch.Size([J])
        self.mean_module = gpytorch.means.ZeroMean(batch_shape=batch)
        self.covar_module = gpytorch.kernels.ScaleKernel(
            gpytorch.kernels.RBFKernel(ard_num_dims=X.shape[-1], batch_shape=batch), batch_shape=batch
        )

    def forward(self, x):
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


class GPyTorch:
    """GPyTorch ExactGP, batch_shape [7], initialized with ``ours``' hyperparameter values."""

    name = "GPyTorch"

    def __init__(self, ours: Ours):
        J, N = ours.Y.shape
        self.N = N
        self.X = ours.X.unsqueeze(0).expand(J, N, ours.X.shape[1])
        self.Y = ours.Y
        noise = ours.noise
        # The default noise bound is GreaterThan(1e-4); lower it only where the data need it, so
        # the actual noise equals ours (the transform is softplus(raw) + bound either way).
        bound = min(1e-4, 0.5 * float(noise.min()))
        self.likelihood = gpytorch.likelihoods.GaussianLikelihood(
            batch_shape=torch.Size([J]), noise_constraint=gpytorch.constraints.GreaterThan(bound)
        ).to(DTYPE)
        self.model = _BatchSE(self.X, self.Y, self.likelihood, J).to(DTYPE)
        self.model.covar_module.base_kernel.initialize(lengthscale=ours.lengthscale[:, None, :].clone())
        self.model.covar_module.initialize(outputscale=ours.variance.clone())
        self.likelihood.initialize(noise=noise[:, None].clone())
        self.model.train()
        self.likelihood.train()
        self.mll = gpytorch.mlls.ExactMarginalLogLikelihood(self.likelihood, self.model)
        self.raw = {
            "lengthscale": (self.model.covar_module.base_kernel.raw_lengthscale, self.model.covar_module.base_kernel.raw_lengthscale_constraint),
            "outputscale": (self.model.covar_module.raw_outputscale, self.model.covar_module.raw_outputscale_constraint),
            "noise": (self.likelihood.noise_covar.raw_noise, self.likelihood.noise_covar.raw_noise_constraint),
        }

    def values(self) -> dict[str, torch.Tensor]:
        with torch.no_grad():
            return {
                "lengthscale": self.model.covar_module.base_kernel.lengthscale[:, 0, :].clone(),
                "outputscale": self.model.covar_module.outputscale.clone(),
                "noise": self.likelihood.noise[:, 0].clone(),
            }

    def evaluate(self):
        """(forward s, backward s, Σ_j −log p_j, None); gradients land in ``.grad``."""
        self.model.zero_grad(set_to_none=True)
        t0 = time.perf_counter()
        output = self.model(self.X)
        mll = self.mll(output, self.Y)  # [7], each log p_j / N
        loss = -mll.sum()
        t1 = time.perf_counter()
        loss.backward()
        t2 = time.perf_counter()
        return t1 - t0, t2 - t1, -(mll.detach() * self.N).sum().item(), None

    def value_gradients(self) -> dict[str, torch.Tensor]:
        """d(Σ −log p)/d(positive value), from the raw gradients and the constraint transforms."""
        out = {}
        for name, (raw, constraint) in self.raw.items():
            r = raw.detach().clone().requires_grad_(True)
            (dvalue_draw,) = torch.autograd.grad(constraint.transform(r).sum(), r)  # elementwise transform
            g = raw.grad / dvalue_draw * self.N  # mll is divided by N
            out[name] = g[:, 0, :] if name == "lengthscale" else (g[:, 0] if name == "noise" else g)
        return out


@contextlib.contextmanager
def gpytorch_cholesky():
    with contextlib.ExitStack() as stack:
        stack.enter_context(gpytorch.settings.max_cholesky_size(10**9))
        stack.enter_context(gpytorch.settings.fast_computations(covar_root_decomposition=False, log_prob=False, solves=False))
        yield


def rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-300))


def summary(xs: list[float]) -> dict:
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs), "all": xs}


# -- benchmark -----------------------------------------------------------------------------------
def bench_size(X: np.ndarray, Y: np.ndarray, N: int, iterations: int) -> dict:
    say(f"\n== N = {N} ({Y.shape[0]} joints, D = {X.shape[1]}, float64, {torch.get_num_threads()} threads) ==")
    ours = Ours(X[:N], Y[:, :N])
    gpt = GPyTorch(ours)
    ours_values = {"lengthscale": ours.lengthscale, "outputscale": ours.variance, "noise": ours.noise}
    hp_diff = {k: rel(v, ours_values[k]) for k, v in gpt.values().items()}
    say("  hyperparameter mapping, max rel. diff GPyTorch vs ours: " + ", ".join(f"{k} {v:.1e}" for k, v in hp_diff.items()))

    impls = (ours, gpt)
    times = {impl.name: {"total": [], "forward": [], "backward": []} for impl in impls}
    nll = {}
    grads = {}
    # warm-up (excluded), also the correctness check
    for impl in impls:
        f, b, value, g = impl.evaluate()
        nll[impl.name] = value
        grads[impl.name] = impl.value_gradients(g) if impl is ours else impl.value_gradients()
        say(f"  warm-up   {impl.name:10s} {f + b:8.3f} s  (forward {f:.3f}, backward {b:.3f})   sum_j -log p_j = {value:.10e}")
    nll_rel = abs(nll[ours.name] - nll[gpt.name]) / abs(nll[gpt.name])
    grad_rel = {k: rel(grads[ours.name][k], grads[gpt.name][k]) for k in grads[ours.name]}
    say(f"  check: |NLL ours - NLL GPyTorch| / |NLL GPyTorch| = {nll_rel:.2e}; gradient max rel. diff: "
        + ", ".join(f"{k} {v:.1e}" for k, v in grad_rel.items()))

    for it in range(1, iterations + 1):
        for impl in (impls if it % 2 else impls[::-1]):  # alternate the order
            f, b, value, _ = impl.evaluate()
            t = times[impl.name]
            t["total"].append(f + b)
            t["forward"].append(f)
            t["backward"].append(b)
            say(f"  iter {it:3d}  {impl.name:10s} {f + b:8.3f} s  (forward {f:.3f}, backward {b:.3f})")

    result = {"N": N, "nll_sum": nll, "nll_rel_diff": nll_rel, "grad_rel_diff": grad_rel, "hyperparameter_rel_diff": hp_diff}
    for name, t in times.items():
        result[name] = {k: summary(v) for k, v in t.items()}
    result["ratio_ours_over_gpytorch"] = result[ours.name]["total"]["median"] / result[gpt.name]["total"]["median"]
    say(f"  median: ours {result[ours.name]['total']['median']:.3f} s, GPyTorch {result[gpt.name]['total']['median']:.3f} s, "
        f"ratio ours/GPyTorch {result['ratio_ours_over_gpytorch']:.2f}")
    del ours, gpt
    return result


def markdown(results: list[dict], iterations: int) -> str:
    def cell(s):
        return f"{s['median']:.3f} ({s['min']:.3f}–{s['max']:.3f})"

    lines = [
        f"Seconds per marginal-likelihood evaluation (value + gradient), median (min–max) of {iterations} runs; "
        f"{torch.get_num_threads()} threads, float64, 7 joints × SE-ARD on 21 inputs.",
        "",
        "| N | gpfl_drake [s] | GPyTorch [s] | ours / GPyTorch | ours fwd / bwd [s] | GPyTorch fwd / bwd [s] | NLL rel. diff | grad rel. diff |",
        "|---:|---|---|---:|---|---|---:|---:|",
    ]
    for r in results:
        o, g = r["gpfl_drake"], r["GPyTorch"]
        lines.append(
            f"| {r['N']} | {cell(o['total'])} | {cell(g['total'])} | {r['ratio_ours_over_gpytorch']:.2f} "
            f"| {o['forward']['median']:.3f} / {o['backward']['median']:.3f} "
            f"| {g['forward']['median']:.3f} / {g['backward']['median']:.3f} "
            f"| {r['nll_rel_diff']:.1e} | {max(r['grad_rel_diff'].values()):.1e} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=[1000, 2000], help="numbers of training points N (default: 1000 2000)")
    p.add_argument("--iterations", type=int, default=5, help="timed evaluations per method and size, after 1 warm-up (default: 5)")
    p.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: leave as is)")
    p.add_argument("--data", default=None, help="npz: a gpfl_drake data set, or arrays X [N, 21] and Y [7, N] (default: collect_dataset(seed=1))")
    p.add_argument("--json", default=str(DEFAULT_JSON), help=f"where to write the results (default: {DEFAULT_JSON})")
    args = p.parse_args(argv)
    if args.iterations < 1:
        p.error("--iterations must be >= 1")
    if args.threads is not None:
        torch.set_num_threads(args.threads)

    X, Y, data_info = load_data(args.data)
    load_before = os.getloadavg()
    if load_before[0] > 0.5:
        say(f"warning: 1-min load average is {load_before[0]:.2f} before the benchmark (other processes use the CPU; "
            f"{os.cpu_count()} CPUs): timings will be noisy")
    too_big = [n for n in args.sizes if n > X.shape[0]]
    if too_big:
        p.error(f"sizes {too_big} exceed the {X.shape[0]} samples available")
    start = time.perf_counter()
    results = []
    with gpytorch_cholesky():
        for N in args.sizes:
            results.append(bench_size(X, Y, N, args.iterations))
    seconds = time.perf_counter() - start

    table = markdown(results, args.iterations)
    say("\n" + table)
    report = {
        "benchmark": "marginal-likelihood evaluation (value + gradient), 7-joint SE model",
        "command": " ".join([Path(sys.executable).name] + sys.argv),
        "iterations": args.iterations,
        "warmup": 1,
        "threads": torch.get_num_threads(),
        "versions": {"python": platform.python_version(), "torch": torch.__version__, "gpytorch": gpytorch.__version__, "numpy": np.__version__},
        "cpu": cpu_name(),
        "data": data_info,
        "gpytorch_settings": "max_cholesky_size(1e9), fast_computations(covar_root_decomposition=False, log_prob=False, solves=False)",
        "seconds_total": seconds,
        "load_average_before": list(load_before),
        "load_average_after": list(os.getloadavg()),
        "cpu_count": os.cpu_count(),
        "results": results,
        "table_markdown": table,
    }
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    say(f"\nwrote {out} ({seconds:.0f} s of benchmarking)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
