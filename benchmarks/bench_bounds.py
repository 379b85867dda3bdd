"""How close the compiled passes of the control step are to what this machine allows: the vector
floating-point peak and the memory bandwidths, measured here, against each pass's operation count
and bytes, and the pass itself timed warm and with its training constants pushed out of the
caches (what other programs on the machine, or the simulator's own work between steps, do).

    python benchmarks/bench_bounds.py                               # ~1 min on 2 idle cores
    python benchmarks/bench_bounds.py --json /tmp/bounds.json --calls 200

The passes run on seeded synthetic posteriors of the iiwa's size (7 joints, N = 5000, the SE one
foldable like the trained models; :func:`se_evaluator`, :func:`gip_evaluator`): a pass's time does
not depend on the numbers in its constants. Per pass and output-point, the vector operations are
counted from the pass's formulas (:data:`OPS`); the bytes are those of the arrays the pass reads
per call. Lower bounds: ``ops / peak`` (every operation on the two FMA pipes at full rate) and
``bytes / bandwidth`` (from L3, or from memory when cold). Output: a markdown table on stdout and
JSON (default ``benchmarks/results/bounds.json``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from _machine import machine_record  # benchmarks/_machine.py (this directory is on sys.path)


def _exp_ops() -> int:
    """Vector operations of the passes' ``exp``: the clamp, ``t``, ``k``, the two-part reduction (2),
    the Horner steps (one FMA per coefficient after the first) and the scale."""
    from gpfl_drake.fastpath._sekernel import EXP_POLYNOMIAL

    return 5 + len(EXP_POLYNOMIAL) - 1 + 1


#: Vector operations per output and training point (n = 7 joints, 21 inputs), from the passes'
#: formulas (gpfl_drake/fastpath/_sekernel.py, _gipkernel.py; tests/test_bench_bounds.py counts
#: them in the generated source): SE GP-FL: 21 FMAs for the exponent, the exponential, one FMA
#: into the sum; SE GP-FL-DCE: 7 + 8 for the two exponents, two exponentials, 9 FMAs into the
#: sums; GIP: 7 factors of 4 FMAs and 7 products, 7 + 1 into M̂ and ĝ, 14 FMAs and 2 more for the
#: velocity term.
N_JOINTS = 7
OPS = {"SE GP-FL": 3 * N_JOINTS + _exp_ops() + 1, "SE GP-FL-DCE": N_JOINTS + (N_JOINTS + 1) + 2 * _exp_ops() + (N_JOINTS + 2),
       "GIP (GP-FL and GP-FL-DCE)": 5 * N_JOINTS + (N_JOINTS + 1) + (2 * N_JOINTS + 2)}

LANES = 4  # float64 lanes of a 256-bit vector (AVX2; Zen 4 runs a 512-bit operation as two 256-bit halves)


def se_evaluator(n: int = N_JOINTS, N: int = 5000, seed: int = 0):
    """An SEEvaluator over seeded random data and hyperparameters (lengthscales near e^1.5, so
    its constants are foldable like the trained iiwa models'), and its inputs X."""
    import torch

    from gpfl_drake.fastpath import SEEvaluator
    from gpfl_drake.kernels import SquaredExponential

    rng = np.random.default_rng(seed)
    kernel = SquaredExponential(range(3 * n), n)
    kernel.load_parameters({k: torch.as_tensor(rng.normal(1.5 if k == "lengthscale" else 0.0, 0.3, tuple(t.shape)))
                            for k, t in kernel.named_parameters().items()})
    X = np.hstack([rng.uniform(-1, 1, (N, n)), rng.normal(0, 1, (N, n)), rng.normal(0, 2, (N, n))])
    return SEEvaluator(kernel, X, rng.normal(0, 1e4, (n, N)), n), X


def gip_evaluator(n: int = N_JOINTS, N: int = 5000, seed: int = 0):
    """A GIPEvaluator (revolute joints, with viscous friction) over seeded random data and hyperparameters, and its inputs X."""
    import torch

    from gpfl_drake.fastpath import GIPEvaluator
    from gpfl_drake.kernels import GIP, ViscousFriction, velocity_dims

    rng = np.random.default_rng(seed)
    kernel = GIP(("revolute",) * n, n) + ViscousFriction(velocity_dims(n), n)
    kernel.load_parameters({k: torch.as_tensor(rng.normal(0.0, 0.5, tuple(t.shape))) for k, t in kernel.named_parameters().items()})
    X = np.hstack([rng.uniform(-2, 2, (N, n)), rng.normal(0, 1, (N, n)), rng.normal(0, 2, (N, n))])
    return GIPEvaluator(kernel, X, rng.normal(0, 1e4, (n, N)), n), X


def interleaved_medians_us(fns, calls: int, junk=None) -> list[float]:
    """Each of ``fns`` called ``calls`` times, interleaved (one call of each in turn, ``junk.sum()``
    before each call where given: its bytes pushed through the caches); the median of each [µs]."""
    samples = [[] for _ in fns]
    for _ in range(calls):
        for i, fn in enumerate(fns):
            if junk is not None:
                junk.sum()
            start = time.perf_counter()
            fn()
            samples[i].append(time.perf_counter() - start)
    return [float(np.median(s)) * 1e6 for s in samples]


def peak_vector_ops_per_s(repeats: int = 7) -> float:
    """Vector FP operations per second of one thread: independent chains of ``y = y·y + c`` (one
    FMA each, not foldable) over an L1-resident array, vectorised by LLVM as the passes are."""
    import numba

    chain = "".join(f"            y = y * y + {-0.3 - 0.01 * i!r}\n" for i in range(8))
    source = ("@numba.njit(fastmath=True, boundscheck=False)\ndef kernel(x, reps):\n    t = 0.0\n    for r in range(reps):\n"
              "        for k in range(x.shape[0]):\n            y = x[k]\n" + chain + "            t += y\n    return t\n")
    namespace = {"numba": numba}
    exec(source, namespace)  # our own generated text, as the passes' modules are
    kernel = namespace["kernel"]
    x = np.random.default_rng(0).uniform(-0.2, 0.2, 1024)
    kernel(x, 1)
    reps, best = 2000, np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        kernel(x, reps)
        best = min(best, time.perf_counter() - start)
    return reps * x.size * 9 / LANES / best  # 8 FMAs and one addition per element


def bandwidths(calls: int = 60) -> dict:
    """Streaming read bandwidth [bytes/s] of one thread, medians: 0.25 MB read again and again
    (``L2``), 3.4 MB after 2 MB of other reads (``L3``: out of L2, in L3), 3.4 MB after 64 MB
    (``memory``: out of L3)."""
    import numba

    @numba.njit(fastmath=True, boundscheck=False)
    def total(a):
        t = 0.0
        for k in range(a.shape[0]):
            t += a[k]
        return t

    out = {}
    for label, mb, junk_mb in (("L2", 0.25, 0), ("L3", 3.4, 2), ("memory", 3.4, 64)):
        x, junk = np.ones(int(mb * 2**20 / 8)), np.ones(max(1, junk_mb * 2**20 // 8))
        total(x)
        samples = []
        for _ in range(calls):
            if junk_mb:
                total(junk)
            start = time.perf_counter()
            total(x)
            samples.append(time.perf_counter() - start)
        out[label] = x.nbytes / float(np.median(samples))
    return out


def passes():
    """``{name: (call, bytes read per call, output-points per call)}`` for the three compiled passes, one thread."""
    se, X = se_evaluator()
    gip, _ = gip_evaluator()
    n = se.n
    q, v, a = X[3, :n] + 0.05, X[3, n : 2 * n] + 0.05, X[3, 2 * n :] + 0.3
    fl_bytes = sum(c.nbytes for c in se._fl_constants)
    U, *dce = se._dce_constants
    dce_bytes = U[: 2 * n].nbytes + sum(c.nbytes for c in dce)  # the DCE pass reads the position and velocity rows of U
    gip_bytes = sum(getattr(gip, name).nbytes for name in ("S", "Cc", "AT", "VT", "alpha"))
    return {"SE GP-FL": (lambda: se.inverse_dynamics(q, v, a), fl_bytes, se.J * U.shape[1]),
            "SE GP-FL-DCE": (lambda: se.components(q, v), dce_bytes, se.J * U.shape[1]),
            "GIP (GP-FL and GP-FL-DCE)": (lambda: gip.components(q, v), gip_bytes, gip.J * gip.S.shape[1])}


def time_pass(call, calls: int, evict_mb: int) -> float:
    """Median seconds of ``calls`` calls, ``evict_mb`` MB of other memory read before each (0: warm)."""
    junk = np.ones(evict_mb * 2**20 // 8) if evict_mb else None
    return interleaved_medians_us([call], calls, junk)[0] * 1e-6


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calls", type=int, default=300, help="timed calls per pass and condition")
    parser.add_argument("--json", type=Path, default=Path(__file__).resolve().parent / "results" / "bounds.json")
    args = parser.parse_args(argv)
    if args.calls < 1:
        parser.error("--calls must be >= 1")
    print("peak and bandwidths ...", file=sys.stderr, flush=True)
    peak = peak_vector_ops_per_s()
    bw = bandwidths()
    rows = []
    for name, (call, nbytes, points) in passes().items():
        print(f"{name} ...", file=sys.stderr, flush=True)
        warm, l3, cold = (time_pass(call, args.calls, mb) for mb in (0, 2, 64))
        ops = OPS[name] * points / LANES
        rows.append({"pass": name, "output_points": points, "vector_ops": ops, "bytes": nbytes,
                     "fp_bound_s": ops / peak, "l3_bound_s": nbytes / bw["L3"], "memory_bound_s": nbytes / bw["memory"],
                     "warm_s": warm, "l2_evicted_s": l3, "l3_evicted_s": cold})
    report = {"command": "python " + " ".join([os.path.relpath(__file__)] + (argv if argv is not None else sys.argv[1:])),
              "peak_vector_ops_per_s": peak, "lanes": LANES, "bandwidth_bytes_per_s": bw, "passes": rows, "machine": machine_record()}
    print(markdown(report))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=2))
    print(f"\nwrote {args.json}", file=sys.stderr)
    return 0


def markdown(report: dict) -> str:
    us = lambda s: f"{s * 1e6:.0f}"
    bw = report["bandwidth_bytes_per_s"]
    lines = [f"vector FP peak {report['peak_vector_ops_per_s'] / 1e9:.2f} G ops/s ({report['lanes']} float64 lanes); streaming read "
             f"{bw['L2'] / 1e9:.0f} GB/s from L2, {bw['L3'] / 1e9:.0f} GB/s from L3, {bw['memory'] / 1e9:.0f} GB/s from memory", "",
             "| pass | vector ops per output-point | MB per call | FP bound [µs] | L3 bound [µs] | memory bound [µs] | warm [µs] | out of L2 [µs] | out of L3 [µs] | warm / FP bound |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in report["passes"]:
        lines.append(f"| {r['pass']} | {OPS[r['pass']]} | {r['bytes'] / 2**20:.2f} | {us(r['fp_bound_s'])} | {us(r['l3_bound_s'])} | "
                     f"{us(r['memory_bound_s'])} | {us(r['warm_s'])} | {us(r['l2_evicted_s'])} | {us(r['l3_evicted_s'])} | "
                     f"{r['warm_s'] / r['fp_bound_s']:.1f}× |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
