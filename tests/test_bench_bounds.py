"""Tests of benchmarks/bench_bounds.py: its operation counts are those of the generated passes (counted
here in their source text, independently of the formulas the script writes), and its table is the
JSON's."""

import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import bench_bounds  # noqa: E402

from gpfl_drake.fastpath import _gipkernel, _sekernel  # noqa: E402

n = bench_bounds.N_JOINTS


def _loop_bodies(source: str) -> list[str]:
    """The lines inside each ``for k`` loop of a generated span (the per-point work)."""
    lines, bodies = source.splitlines(), []
    for i, line in enumerate(lines):
        if line.strip().startswith("for k in range("):
            indent = len(line) - len(line.lstrip())
            body = []
            for nxt in lines[i + 1:]:
                if len(nxt) - len(nxt.lstrip()) <= indent:
                    break
                body.append(nxt.strip())
            bodies.append(body)
    return bodies


def test_exp_operation_count_follows_the_polynomial():
    horner = _sekernel.exp_source().count("    p = p * r + ")
    assert horner == len(_sekernel.EXP_POLYNOMIAL) - 1
    assert bench_bounds._exp_ops() == 6 + horner  # clamp, t, k, two reduction FMAs, the scale


def test_se_operation_counts_are_those_of_the_generated_loops():
    (fl,) = [b for b in _loop_bodies(_sekernel.fl_source(3 * n, folded=True)) if any("exp(" in x for x in b)][:1]
    products = sum(len(re.findall(r"z0_\d+ \* u\d+", x)) for x in fl if x.startswith("t0 +="))
    assert products == 3 * n and bench_bounds.OPS["SE GP-FL"] == products + bench_bounds._exp_ops() + 1

    (dce,) = _loop_bodies(_sekernel.dce_source(n, folded=True))
    exponent = sum(len(re.findall(r"z0_\d+ \* u\d+", x)) for x in dce if x.startswith(("e0 =", "f0 =")))
    sums = sum(x.startswith("t0_") for x in dce)
    exps = sum(x.count("exp(") for x in dce)
    assert (exponent, sums, exps) == (2 * n, n + 2, 2)
    assert bench_bounds.OPS["SE GP-FL-DCE"] == exponent + 1 + exps * bench_bounds._exp_ops() + sums  # + 1: e + cv


def test_gip_operation_count_is_that_of_the_generated_loops():
    bodies = _loop_bodies(_gipkernel.kernel_source(("revolute",) * n))
    factors = [b for b in bodies if any(x.startswith("Pb[k]") for x in b)]
    (velocity,) = [b for b in bodies if any(x.startswith("Qb[k]") for x in b)]
    (sums,) = [b for b in bodies if any(x.startswith("P0 = Pb[k]") for x in b)]
    assert len(factors) == n  # one factor loop per joint: 4 FMAs (five coefficients) and one product each
    assert all(len(re.findall(r"\bk0_\d+_\d+\b|\bm0_\d+_[ab]\b", " ".join(b))) == 5 for b in factors)
    velocity_products = len(re.findall(r"[pr]0_\d+ \* x\d+", velocity[-1]))
    sum_terms = sum(x.count("+=") for x in sums[0].split(";"))
    assert (velocity_products, sum_terms) == (2 * n, n + 2)
    assert bench_bounds.OPS["GIP (GP-FL and GP-FL-DCE)"] == 5 * n + (n + 1) + velocity_products + 2


def test_the_table_is_the_reports():
    report = {"peak_vector_ops_per_s": 7e9, "lanes": 4, "bandwidth_bytes_per_s": {"L2": 7e10, "L3": 6e10, "memory": 2e10},
              "passes": [{"pass": "SE GP-FL", "output_points": 35000, "vector_ops": 39 * 35000 / 4, "bytes": 2**20,
                          "fp_bound_s": 39 * 35000 / 4 / 7e9, "l3_bound_s": 2**20 / 6e10, "memory_bound_s": 2**20 / 2e10,
                          "warm_s": 1e-4, "l2_evicted_s": 1.1e-4, "l3_evicted_s": 1.5e-4}]}
    table = bench_bounds.markdown(report)
    row = [line for line in table.splitlines() if line.startswith("| SE GP-FL |")][0]
    assert row == "| SE GP-FL | 39 | 1.00 | 49 | 17 | 52 | 100 | 110 | 150 | 2.1× |"
    assert "7.00 G ops/s" in table and "20 GB/s from memory" in table


def test_interleaved_medians_call_each_in_turn_and_read_the_junk_before_each():
    """The timing loop of bench_bounds: one call of each function in turn, the junk read before
    every call, each function's own median: a 2 ms call reads ≥ 2000 µs, an empty one far less."""
    import time

    order, reads = [], []

    class Junk:
        def sum(self):
            reads.append(len(order))

    def slow():
        order.append("slow")
        time.sleep(0.002)

    def fast():
        order.append("fast")

    slow_us, fast_us = bench_bounds.interleaved_medians_us([slow, fast], 3, Junk())
    assert order == ["slow", "fast"] * 3 and reads == [0, 1, 2, 3, 4, 5]
    assert slow_us >= 2000 and fast_us < 500
    assert bench_bounds.interleaved_medians_us([fast], 2)[0] < 500 and len(order) == 8  # no junk: nothing read
