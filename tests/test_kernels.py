"""Tests of gpfl_drake.kernels against independent ground truth: PSD/symmetry properties, naive
loop implementations of the paper's formulas, the GIP kernel's explicit feature map, GIP composed
of other parts, the spec / parameter round trips (with the model files' older GIP layout) and
their error paths."""

import json
import math

import numpy as np
import pytest
import torch

from gpfl_drake.kernels import (
    GIP,
    Linear,
    PrismaticFactor,
    Product,
    Quadratic,
    QuadraticProducts,
    RevoluteFactor,
    SquaredExponential,
    Sum,
    ViscousFriction,
    gip_terms,
    kernel_from_spec,
    upgrade_spec,
    velocity_dims,
)
from helpers import randomize

J = 3  # outputs served at once
NJ = 3  # joints: inputs are x = (q, v, vdot) in R^{3 NJ}
D = 3 * NJ
TYPES = ("revolute", "prismatic", "revolute")


def random_inputs(n_points: int, seed: int, joint_types=TYPES) -> np.ndarray:
    """Random (q, v, vdot): revolute angles over several turns, prismatic positions in metres."""
    rng = np.random.default_rng(seed)
    n = len(joint_types)
    q = np.where(np.array(joint_types) == "revolute", rng.uniform(-4.0, 4.0, (n_points, n)), rng.uniform(-1.5, 1.5, (n_points, n)))
    v = rng.normal(0.0, 1.5, (n_points, n))
    a = rng.normal(0.0, 3.0, (n_points, n))
    return np.hstack([q, v, a])


KERNEL_FACTORIES = {
    "se": lambda: SquaredExponential(range(D), J),
    "se_subset": lambda: SquaredExponential([0, 4, 8], J),
    "linear": lambda: Linear([3, 4, 5], J),
    "linear_offset": lambda: Linear([6, 7, 8], J, offset=True),
    "quadratic": lambda: Quadratic([3, 4, 5], J),
    "quadratic_products": lambda: QuadraticProducts([3, 4, 5], J),
    "revolute": lambda: RevoluteFactor(0, J),
    "prismatic": lambda: PrismaticFactor(1, J),
    "viscous_friction": lambda: ViscousFriction([3, 4, 5], J),
    "gip_friction": lambda: GIP(TYPES, J) + ViscousFriction(velocity_dims(NJ), J),
    "gip_nofriction": lambda: GIP(TYPES, J),
    "gip_revolute_only": lambda: GIP(("revolute",) * NJ, J) + ViscousFriction(velocity_dims(NJ), J),
    # GIP composed of other parts: free monomial weights for q̇, no factor for q1 (the ablation's)
    "gip_products_without_q1": lambda: GIP(TYPES, J, velocity=QuadraticProducts(velocity_dims(NJ), J),
                                           positions=[PrismaticFactor(1, J), RevoluteFactor(2, J)]) + ViscousFriction(velocity_dims(NJ), J),
    "gip_no_positions": lambda: GIP(TYPES, J, positions=[]),
    "sum": lambda: Sum(SquaredExponential(range(D), J), Linear([6, 7, 8], J, offset=True)),
    "product": lambda: Product(RevoluteFactor(0, J), Quadratic([3, 4, 5], J)),
    "nested": lambda: SquaredExponential([0, 1], J) * Linear([6], J) + GIP(TYPES, J),
}


@pytest.fixture(params=sorted(KERNEL_FACTORIES), ids=sorted(KERNEL_FACTORIES))
def any_kernel(request):
    seed = sorted(KERNEL_FACTORIES).index(request.param)
    return request.param, randomize(KERNEL_FACTORIES[request.param](), seed, scale=0.6)


# -- properties shared by every kernel ---------------------------------------------------------------
def test_gram_matrix_symmetric_psd_with_matching_diag(any_kernel):
    name, k = any_kernel
    X = random_inputs(40, seed=1)
    K = k(X).numpy()
    assert K.shape == (J, 40, 40)
    assert np.all(np.isfinite(K))
    np.testing.assert_allclose(K, K.transpose(0, 2, 1), rtol=1e-12, atol=1e-12 * np.abs(K).max())
    for j in range(J):
        eig = np.linalg.eigvalsh(0.5 * (K[j] + K[j].T))
        assert eig.max() > 0, name
        assert eig.min() >= -1e-9 * eig.max(), (name, j, eig.min(), eig.max())
    d = k.diag(X).numpy()
    assert d.shape == (J, 40)
    np.testing.assert_allclose(d, np.diagonal(K, axis1=1, axis2=2), rtol=1e-12, atol=1e-13 * np.abs(d).max())
    # the outputs really are distinct GPs (random hyperparameters per output)
    assert not np.allclose(K[0], K[1])


def test_cross_covariance_is_transpose(any_kernel):
    _, k = any_kernel
    X1, X2 = random_inputs(13, seed=2), random_inputs(8, seed=3)
    K12, K21 = k(X1, X2).numpy(), k(X2, X1).numpy()
    assert K12.shape == (J, 13, 8)
    np.testing.assert_allclose(K12, K21.transpose(0, 2, 1), rtol=1e-12, atol=1e-13 * np.abs(K12).max())
    # a block of the joint Gram matrix
    K = k(np.vstack([X1, X2])).numpy()
    np.testing.assert_allclose(K12, K[:, :13, 13:], rtol=1e-11, atol=1e-12 * np.abs(K12).max())


# -- naive references, straight from the paper's formulas ----------------------------------------------
def v(kernel, name):
    return kernel.value(name).numpy()


def naive_se(k, x, y, j):
    ell, lam = v(k, "lengthscale")[j], v(k, "variance")[j]
    return lam * math.exp(-0.5 * sum((x[d] - y[d]) ** 2 / ell[i] ** 2 for i, d in enumerate(k.dims)))


def naive_linear(k, x, y, j):
    w = v(k, "weights")[j]
    out = sum(w[i] * x[d] * y[d] for i, d in enumerate(k.dims))
    return out + (v(k, "offset")[j] if k.has_offset else 0.0)


def naive_quadratic(k, x, y, j):
    w1, w2 = v(k, "w1")[j], v(k, "w2")[j]
    a = sum(w1[i] * x[d] * y[d] for i, d in enumerate(k.dims))
    b = sum(w2[i] * x[d] * y[d] for i, d in enumerate(k.dims))
    return a * b


def naive_quadratic_products(k, x, y, j):
    w = v(k, "weights")[j]
    pairs = [(d, e) for i, d in enumerate(k.dims) for e in k.dims[i:]]  # d <= e, row by row
    return sum(w[m] * x[d] * x[e] * y[d] * y[e] for m, (d, e) in enumerate(pairs))


def naive_revolute(k, x, y, j):
    (a_s, a_c, a0), (b_s, b_c), (d_s, d_c) = v(k, "a")[j], v(k, "b")[j], v(k, "d")[j]
    s, c, s2, c2 = math.sin(x[k.dim]), math.cos(x[k.dim]), math.sin(y[k.dim]), math.cos(y[k.dim])
    return (a_s * s * s2 + a_c * c * c2 + a0) + (b_s * s * s2 + b_c * c * c2) * (d_s * s * s2 + d_c * c * c2)


def naive_prismatic(k, x, y, j):
    (a_q, a0), (b,), (d,) = v(k, "a")[j], v(k, "b")[j], v(k, "d")[j]
    q, q2 = x[k.dim], y[k.dim]
    return (a_q * q * q2 + a0) + (b * q * q2) * (d * q * q2)


def naive_gip(k, x, y, j):
    """Paper eq. 7: (k_acc + k_vel) · Π_i k_pos,i, whatever the parts."""
    pos = 1.0
    for f in k.pos:
        pos *= naive(f, x, y, j)
    return (naive(k.acc, x, y, j) + naive(k.vel, x, y, j)) * pos


def naive(k, x, y, j):
    if isinstance(k, Sum):
        return naive(k.k1, x, y, j) + naive(k.k2, x, y, j)
    if isinstance(k, Product):
        return naive(k.k1, x, y, j) * naive(k.k2, x, y, j)
    return {
        SquaredExponential: naive_se,
        Linear: naive_linear,
        ViscousFriction: naive_linear,
        Quadratic: naive_quadratic,
        QuadraticProducts: naive_quadratic_products,
        RevoluteFactor: naive_revolute,
        PrismaticFactor: naive_prismatic,
        GIP: naive_gip,
    }[type(k)](k, x, y, j)


def test_kernel_equals_naive_loop_reference(any_kernel):
    name, k = any_kernel
    X1, X2 = random_inputs(7, seed=4), random_inputs(6, seed=5)
    ref = np.array([[[naive(k, x, y, j) for y in X2] for x in X1] for j in range(J)])
    got = k(X1, X2).numpy()
    np.testing.assert_allclose(got, ref, rtol=1e-11, atol=1e-12 * np.abs(ref).max(), err_msg=name)
    # and on coincident points (the diag path)
    ref_d = np.array([[naive(k, x, x, j) for x in X1] for j in range(J)])
    np.testing.assert_allclose(k.diag(X1).numpy(), ref_d, rtol=1e-11, atol=1e-12 * np.abs(ref_d).max(), err_msg=name)


def test_se_known_values():
    """Hand-computed values: one output, lengthscales (1, 2), variance 3."""
    k = SquaredExponential([0, 1], 1, lengthscale=[[1.0, 2.0]], variance=[3.0])
    X1 = np.array([[0.0, 0.0], [1.0, 2.0]])
    X2 = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 4.0]])
    expected = 3.0 * np.exp(-0.5 * np.array([[0.0, 1.0, 4.0], [2.0, 1.0, 2.0]]))
    np.testing.assert_allclose(k(X1, X2).numpy()[0], expected, rtol=1e-14)


# -- the GIP kernel's explicit feature map -------------------------------------------------------------
def gip_features(k: Sum, X: np.ndarray, j: int) -> np.ndarray:
    """phi(x) with the weights folded in, for GIP + ViscousFriction on 2 joints (revolute, prismatic):

    [ (sqrt(wa) * vdot, sqrt(sigma0))  ⊕  (sqrt(w1_a w2_b) v_a v_b)_{a,b} ]  ⊗  phi_rev(q1) ⊗ phi_pri(q2)
    ⊕ sqrt(wf) * v.
    """
    gip, friction = k.k1, k.k2
    wa, s0 = v(gip.acc, "weights")[j], v(gip.acc, "offset")[j]
    w1, w2 = v(gip.vel, "w1")[j], v(gip.vel, "w2")[j]
    (a_s, a_c, a0), (b_s, b_c), (d_s, d_c) = (v(gip.pos[0], n)[j] for n in "abd")
    (p_q, p0), (pb,), (pd,) = (v(gip.pos[1], n)[j] for n in "abd")
    wf = v(friction, "weights")[j]
    rows = []
    for x in X:
        q, vel, acc = x[0:2], x[2:4], x[4:6]
        acc_f = [math.sqrt(wa[0]) * acc[0], math.sqrt(wa[1]) * acc[1], math.sqrt(s0)]
        vel_f = [math.sqrt(w1[a] * w2[b]) * vel[a] * vel[b] for a in range(2) for b in range(2)]
        s, c = math.sin(q[0]), math.cos(q[0])
        # (a_s ss' + a_c cc' + a0) + (b_s ss' + b_c cc')(d_s ss' + d_c cc') expanded by hand
        rev = [math.sqrt(a_s) * s, math.sqrt(a_c) * c, math.sqrt(a0), math.sqrt(b_s * d_s) * s * s,
               math.sqrt(b_s * d_c + b_c * d_s) * s * c, math.sqrt(b_c * d_c) * c * c]
        pri = [math.sqrt(p_q) * q[1], math.sqrt(p0), math.sqrt(pb * pd) * q[1] ** 2]
        prod = [f * r * p for f in acc_f + vel_f for r in rev for p in pri]
        fric = [math.sqrt(wf[0]) * vel[0], math.sqrt(wf[1]) * vel[1]]
        rows.append(prod + fric)
    return np.array(rows)


def test_gip_equals_inner_product_of_explicit_feature_map():
    k = randomize(GIP(("revolute", "prismatic"), 2) + ViscousFriction([2, 3], 2), seed=11, scale=0.6)
    types = ("revolute", "prismatic")
    X1, X2 = random_inputs(25, seed=12, joint_types=types), random_inputs(17, seed=13, joint_types=types)
    K = k(X1, X2).numpy()
    for j in range(2):
        P1, P2 = gip_features(k, X1, j), gip_features(k, X2, j)
        assert P1.shape[1] == (3 + 4) * 6 * 3 + 2
        ref = P1 @ P2.T
        np.testing.assert_allclose(K[j], ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max())
    # the Gram matrix has rank at most the feature dimension (a finite-dimensional kernel)
    X = random_inputs(200, seed=14, joint_types=types)
    eig = np.linalg.eigvalsh(k(X).numpy()[0])
    # the features span fewer directions than their count: v_a v_b = v_b v_a and s² + c² = 1 leave
    # (2 acc + 1 offset + 3 velocity products) × (5 revolute × 3 prismatic) + 2 friction = 92
    rank = np.linalg.matrix_rank(gip_features(k, X, 0))
    assert rank == 6 * 15 + 2
    assert np.sum(eig > 1e-9 * eig.max()) == rank


def test_gip_posterior_mean_is_affine_in_acceleration():
    """Structural property the component estimates rely on: k(x, X) is affine in vdot of x."""
    k = randomize(GIP(TYPES, 1), seed=21, scale=0.6)
    Xtr = random_inputs(10, seed=22)
    x = random_inputs(1, seed=23)[0]
    x0, x1, x2 = x.copy(), x.copy(), x.copy()
    x0[2 * NJ :] = 0.0
    x1[2 * NJ :] = 1.0
    x2[2 * NJ :] = 2.0
    K = k(np.vstack([x0, x1, x2]), Xtr).numpy()[0]
    np.testing.assert_allclose(K[2] - K[1], K[1] - K[0], rtol=1e-10, atol=1e-12 * np.abs(K).max())


# -- round trips and error paths ---------------------------------------------------------------------
def test_spec_round_trip_gives_same_kernel(any_kernel):
    name, k = any_kernel
    spec = json.loads(json.dumps(k.spec()))  # JSON-able
    k2 = kernel_from_spec(spec, J)
    assert type(k2) is type(k)
    assert k2.spec() == k.spec()
    params = k.named_parameters()
    assert set(k2.named_parameters()) == set(params)
    X = random_inputs(20, seed=6)
    assert not torch.allclose(k2(X), k(X))  # defaults differ from the random hyperparameters
    k2.load_parameters({n: t.detach().clone() for n, t in params.items()})
    assert torch.equal(k2(X), k(X))
    assert torch.equal(k2.diag(X), k.diag(X))


def test_named_parameters_round_trip_and_independence():
    k = randomize(GIP(TYPES, J) + ViscousFriction(velocity_dims(NJ), J), seed=31, scale=0.6)
    X = random_inputs(15, seed=32)
    K = k(X).clone()
    saved = {n: t.clone() for n, t in k.named_parameters().items()}
    # dotted names address children: GIP (acc, vel, one factor per joint), then the friction term
    assert {"0.0.weights", "0.0.offset", "0.1.w1", "0.1.w2", "0.2.a", "0.3.b", "0.4.d", "1.weights"} <= set(saved)
    randomize(k, seed=33, scale=0.6)
    assert not torch.allclose(k(X), K)
    k.load_parameters(saved)
    assert torch.equal(k(X), K)
    # loading copies: mutating the source afterwards does not change the kernel
    saved["0.0.offset"].add_(5.0)
    assert torch.equal(k(X), K)


def test_load_parameters_rejects_wrong_shape_and_missing_names():
    k = randomize(GIP(TYPES, J), seed=41, scale=0.6)
    params = {n: t.clone() for n, t in k.named_parameters().items()}
    bad = dict(params)
    bad["1.w1"] = torch.zeros(J, NJ + 1, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"1\.w1"):
        k.load_parameters(bad)
    missing = dict(params)
    del missing["2.b"]
    with pytest.raises(KeyError, match=r"2\.b"):
        k.load_parameters(missing)
    se = SquaredExponential(range(D), J)
    with pytest.raises(ValueError, match="lengthscale"):
        se.load_parameters({"lengthscale": torch.zeros(J, D - 1), "variance": torch.zeros(J)})


@pytest.mark.parametrize(
    "make",
    [
        lambda: SquaredExponential([0, 1], 2, lengthscale=0.0),
        lambda: SquaredExponential([0, 1], 2, variance=-1.0),
        lambda: SquaredExponential([0, 1], 2, lengthscale=[[1.0, float("nan")], [1.0, 1.0]]),
        lambda: Linear([0], 2, weights=float("inf")),
        lambda: Linear([0], 2, offset=-0.5),
        lambda: Quadratic([0], 2, w2=0.0),
        lambda: RevoluteFactor(0, 2, a=[-1.0, 1.0, 1.0]),
        lambda: PrismaticFactor(0, 2, d=0.0),
    ],
    ids=["se_ell0", "se_var_neg", "se_nan", "lin_inf", "lin_offset_neg", "quad_zero", "rev_neg", "pri_zero"],
)
def test_non_positive_init_raises(make):
    with pytest.raises(ValueError, match="positive"):
        make()


def test_gip_unknown_joint_type_raises():
    with pytest.raises(ValueError, match="ball"):
        GIP(("revolute", "ball"), 1)
    with pytest.raises(ValueError, match="ball"):
        GIP(("revolute", "ball"), 1, positions=[RevoluteFactor(0, 1)])


def test_gip_parts_serving_other_outputs_raise():
    with pytest.raises(ValueError, match="outputs"):
        GIP(TYPES, 2, velocity=Quadratic(velocity_dims(NJ), 3))
    with pytest.raises(ValueError, match="outputs"):
        GIP(TYPES, 2, positions=[RevoluteFactor(0, 2), RevoluteFactor(2, 1)])


# -- GIP + ViscousFriction: the order of the hyperparameters, the terms, the older file layout ----------
def test_friction_is_the_last_hyperparameter_after_gips_own():
    """The search flattens ``named_parameters()`` in order: GIP's acc, vel, position factors, then the
    friction weights — the order of the kernel that held friction as its last child."""
    k = GIP(("revolute", "prismatic"), 2) + ViscousFriction([2, 3], 2)
    assert list(k.named_parameters()) == ["0.0.weights", "0.0.offset", "0.1.w1", "0.1.w2", "0.2.a", "0.2.b", "0.2.d",
                                          "0.3.a", "0.3.b", "0.3.d", "1.weights"]
    assert list(GIP(("revolute",), 1).named_parameters()) == ["0.weights", "0.offset", "1.w1", "1.w2", "2.a", "2.b", "2.d"]


def test_gip_terms_finds_gip_and_its_friction_only():
    gip, friction = GIP(TYPES, J), ViscousFriction(velocity_dims(NJ), J)
    assert gip_terms(gip) == (gip, None)
    both = gip + friction
    assert gip_terms(both) == (gip, friction)
    for other in (friction + gip, gip + Linear(velocity_dims(NJ), J), gip * friction, SquaredExponential(range(D), J), gip + friction + friction):
        assert gip_terms(other) is None


def legacy_gip_reference(params: dict, x, y, j) -> float:
    """The older model files' GIP with friction, read from their hyperparameter names alone
    (``0.`` acc, ``1.`` vel, ``2.``–``4.`` position factors of TYPES, ``5.weights`` friction):
    ``(Σ wa q̈ q̈' + σ0 + (Σ w1 q̇ q̇')(Σ w2 q̇ q̇')) · Π_i k_i(q_i, q_i') + Σ wf q̇ q̇'``."""
    e = {name: np.exp(t.numpy())[j] for name, t in params.items()}
    q, vel, acc = (x[:NJ], y[:NJ]), (x[NJ : 2 * NJ], y[NJ : 2 * NJ]), (x[2 * NJ :], y[2 * NJ :])
    pos = 1.0
    for i, kind in enumerate(TYPES):
        (a, b, d), (u, w) = (e[f"{2 + i}.{n}"] for n in "abd"), (q[0][i], q[1][i])
        if kind == "revolute":
            s, c = math.sin(u) * math.sin(w), math.cos(u) * math.cos(w)
            pos *= a[0] * s + a[1] * c + a[2] + (b[0] * s + b[1] * c) * (d[0] * s + d[1] * c)
        else:
            pos *= a[0] * u * w + a[1] + (b[0] * u * w) * (d[0] * u * w)
    k_acc = float(np.sum(e["0.weights"] * acc[0] * acc[1])) + float(e["0.offset"])
    k_vel = float(np.sum(e["1.w1"] * vel[0] * vel[1])) * float(np.sum(e["1.w2"] * vel[0] * vel[1]))
    return (k_acc + k_vel) * pos + float(np.sum(e["5.weights"] * vel[0] * vel[1]))


def test_older_gip_with_friction_upgrades_to_gip_plus_viscous_friction():
    rng = np.random.default_rng(51)
    shapes = {"0.weights": (J, NJ), "0.offset": (J,), "1.w1": (J, NJ), "1.w2": (J, NJ), "5.weights": (J, NJ)}
    for i, kind in enumerate(TYPES):
        ka = 2 if kind == "revolute" else 1
        shapes.update({f"{2 + i}.a": (J, ka + 1), f"{2 + i}.b": (J, ka), f"{2 + i}.d": (J, ka)})
    params = {name: torch.as_tensor(rng.normal(0.0, 0.6, shape)) for name, shape in shapes.items()}
    legacy = {"type": "GIP", "joint_types": list(TYPES), "friction": True}
    with pytest.raises(ValueError, match="upgrade_spec"):
        kernel_from_spec(legacy, J)
    spec, renamed = upgrade_spec(legacy, params)
    assert legacy == {"type": "GIP", "joint_types": list(TYPES), "friction": True} and "5.weights" in params  # not modified
    assert spec == {"type": "Sum", "children": [{"type": "GIP", "joint_types": list(TYPES)}, {"type": "ViscousFriction", "dims": [3, 4, 5]}]}
    k = kernel_from_spec(spec, J)
    assert set(renamed) == set(k.named_parameters())
    k.load_parameters(renamed)
    X1, X2 = random_inputs(6, seed=52), random_inputs(5, seed=53)
    ref = np.array([[[legacy_gip_reference(params, x, y, j) for y in X2] for x in X1] for j in range(J)])
    np.testing.assert_allclose(k(X1, X2).numpy(), ref, rtol=1e-11, atol=1e-12 * np.abs(ref).max())
    # the same inside a Sum: the prefix of the GIP's names is kept
    outer, outer_params = upgrade_spec({"type": "Sum", "children": [{"type": "Linear", "dims": [0], "offset": False}, legacy]},
                                       {"0.weights": torch.zeros(J, 1), **{f"1.{n}": t for n, t in params.items()}})
    assert set(outer_params) == set(kernel_from_spec(outer, J).named_parameters())
    assert torch.equal(outer_params["1.1.weights"], params["5.weights"]) and torch.equal(outer_params["1.0.2.a"], params["2.a"])


def test_older_gip_without_friction_is_todays_gip():
    legacy = {"type": "GIP", "joint_types": list(TYPES), "friction": False}
    params = {n: t.clone() for n, t in randomize(GIP(TYPES, J), seed=54, scale=0.6).named_parameters().items()}
    spec, same = upgrade_spec(legacy, params)
    assert spec == {"type": "GIP", "joint_types": list(TYPES)} and same.keys() == params.keys()
    for k in (kernel_from_spec(legacy, J), kernel_from_spec(spec, J)):
        assert type(k) is GIP and k.spec() == GIP(TYPES, J).spec()
        k.load_parameters(params)
    X = random_inputs(5, seed=55)
    ref = np.array([[[naive(k, x, y, j) for y in X] for x in X] for j in range(J)])
    np.testing.assert_allclose(k(X).numpy(), ref, rtol=1e-11, atol=1e-12 * np.abs(ref).max())
    # today's specs pass through unchanged
    today = (GIP(TYPES, J) + ViscousFriction(velocity_dims(NJ), J)).spec()
    assert upgrade_spec(today, {})[0] == today
    with pytest.raises(ValueError, match="friction"):
        upgrade_spec({"type": "GIP", "joint_types": list(TYPES), "friction": "yes"}, {})


def test_kernel_from_spec_unknown_type_raises():
    with pytest.raises(ValueError, match="Matern"):
        kernel_from_spec({"type": "Matern", "dims": [0]}, 1)
    with pytest.raises(ValueError):
        kernel_from_spec({}, 1)


def test_composition_with_mismatched_outputs_raises():
    with pytest.raises(ValueError, match="outputs"):
        SquaredExponential([0], 2) + Linear([0], 3)
    with pytest.raises(ValueError, match="outputs"):
        SquaredExponential([0], 2) * Linear([0], 3)
