"""What float32 training constants would cost in accuracy and gain in speed, on the iiwa models.

On the SE and GIP models of the control benchmark (``./cache``, trained if missing, N = 5000), at
``--states`` seeded states near the training data (training points plus N(0, 0.05) on q, q̇ and
N(0, 0.5) on q̈):

- the posterior mean's cancellation: ``Σ_n |α_jn k_j(x, x_n)|`` and its ratio to ``|f_j(x)|`` per
  output (median over the states, and the largest), from the plain kernel;
- the float64 fast path against the plain path: the largest torque difference (GP-FL's
  ``inverse_dynamics``; the GIP torque from its components, as GP-FL-DCE uses it);
- GIP with every training array the pass reads (S, Cc, A, V, α) stored as float32, computed in
  float64 (numba compiles the same pass for those types): the largest torque difference from the
  float64 fast path, and the interleaved speed ratio of the two passes (one thread, same process).

    python benchmarks/ab_precision.py
    python benchmarks/ab_precision.py --states 50 --calls 400 --json /tmp/precision.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from ab_se_passes import interleaved_medians_us  # benchmarks/ab_se_passes.py (this directory is on sys.path)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cache", type=Path, default=Path("cache"))
    parser.add_argument("--states", type=int, default=100)
    parser.add_argument("--calls", type=int, default=600, help="interleaved calls of each GIP pass (float64, float32 storage)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.states < 1 or args.calls < 1:
        parser.error("--states and --calls must be >= 1")
    from gpfl_drake.fastpath._codegen import CHUNKS
    from gpfl_drake.paper.learning import LearningConfig, load_or_collect, load_or_train

    learning = LearningConfig()
    train = load_or_collect(learning, "train", args.cache)
    rng = np.random.default_rng(args.seed)
    idx = rng.choice(len(train), args.states, replace=False)
    n = train.q.shape[1]
    q = train.q[idx] + rng.normal(0, 0.05, (args.states, n))
    v = train.v[idx] + rng.normal(0, 0.05, (args.states, n))
    a = train.vdot[idx] + rng.normal(0, 0.5, (args.states, n))
    out = {"command": " ".join(["python"] + sys.argv), "states": args.states, "seed": args.seed, "models": {}}
    for kind in ("se", "gip"):
        model = load_or_train(learning, kind, train, args.cache)
        post, ev = model.posterior, model.evaluator()
        with torch.no_grad():
            K = post.kernel.forward(torch.as_tensor(np.hstack([q, v, a])), torch.as_tensor(post.X)).numpy()  # [J, M, N]
        terms = K * post.alpha[:, None, :]
        total, f = np.abs(terms).sum(-1), terms.sum(-1)  # [J, M]
        ratio = total / np.abs(f)
        plain = np.array([model.predict(q[i], v[i], a[i]) for i in range(args.states)])
        fast = np.array([ev.inverse_dynamics(q[i], v[i], a[i]) for i in range(args.states)])
        record = {"sum_abs_terms_median": np.median(total, axis=1).tolist(), "cancellation_median": np.median(ratio, axis=1).tolist(),
                  "cancellation_max": float(ratio.max()), "torque_max_abs": float(np.abs(plain).max()),
                  "fast_vs_plain_max_abs_dtau": float(np.abs(fast - plain).max())}
        if kind == "gip":
            f32 = lambda x: np.ascontiguousarray(x, dtype=np.float32)  # noqa: E731
            wide = (ev.W, ev.S, ev.Cc, ev.AT, ev.VT, ev.alpha)
            narrow = (ev.W, f32(ev.S), f32(ev.Cc), f32(ev.AT), f32(ev.VT), f32(ev.alpha))
            rest = (ev.w1, ev.w2, ev.sigma0, ev.wa, ev.Fmat)
            J = post.alpha.shape[0]

            def torque(arrays, i):  # B̂ a + n̂, the pass's last column
                out = np.zeros((CHUNKS + 1, J, n + 3))
                ev._pass(q[i], v[i], a[i], *arrays, *rest, out)
                return out[CHUNKS, :, n + 2]

            record["float32_storage_max_abs_dtau"] = float(max(np.abs(torque(narrow, i) - torque(wide, i)).max() for i in range(args.states)))
            calls = [lambda arrays=arrays: torque(arrays, 0) for arrays in (wide, narrow)]
            for fn in calls:
                fn()  # compiles the float32 signature
            t64, t32 = interleaved_medians_us(calls, args.calls)
            record.update(pass_float64_us=t64, pass_float32_storage_us=t32, float32_over_float64=t32 / t64)
        out["models"][kind] = record
        print(f"{kind}: Σ|αk| median per output {np.round(record['sum_abs_terms_median'], -3).tolist()}; Σ|αk|/|f| median per output "
              f"{np.round(record['cancellation_median'], -2).tolist()}, max {record['cancellation_max']:.1e}; |τ| ≤ {record['torque_max_abs']:.1f} N·m; "
              f"fast vs plain max |Δτ| {record['fast_vs_plain_max_abs_dtau']:.1e} N·m")
        if kind == "gip":
            print(f"gip float32 storage: max |Δτ| {record['float32_storage_max_abs_dtau']:.2e} N·m against the float64 fast path; "
                  f"pass {t64:.1f} µs (float64), {t32:.1f} µs (float32 storage): {t32 / t64:.3f}")
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
