"""Fidelity on wide-excitation data: what sets GIP's accuracy (an ablation), and the nMSE table of
the library's defaults beside the paper's numbers and the peers'.

The data: the paper's protocol (:class:`~gpfl_drake.collection.CollectionConfig`) with each joint's
reference scaled to a standard deviation of 0.3 rad, kept 0.25 rad inside the limits
(:data:`WIDE`), on seeds that the default learning table does not use.

An ablation row changes one thing against the library's previous GIP default (the paper's MPK
velocity kernel, 200 L-BFGS iterations on a 500-point subset): the search (iterations, subset
size, subset seed, restarts), the kernel's velocity part, the friction term. A row's kernel is
composed from the library's parts (:func:`variant_kernel`) and trained by the library's recipe
(:func:`~gpfl_drake.gp.train_posterior`) on the wide training set, then scored on the wide test set
(nMSE per joint, the wall and CPU seconds of its training); rows are cached as JSON in the cache
folder, keyed by everything that makes them.
"""

from __future__ import annotations

import hashlib
import json
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch

from gpfl_drake import __version__
from gpfl_drake.app.learning import LearningConfig, load_or_collect, run_learning
from gpfl_drake.data import InverseDynamicsDataset
from gpfl_drake.gp import SEARCH_REVISION, TrainingOptions, train_posterior
from gpfl_drake.gp_model import make_kernel
from gpfl_drake.kernels import GIP, Kernel, QuadraticProducts, gip_terms, velocity_dims
from gpfl_drake.metrics import nmse_percent
from gpfl_drake.paper.numbers import PAPER_NMSE
from gpfl_drake.progress import bar
from gpfl_drake.validation import integer


@dataclass(frozen=True)
class WideData:
    """The wide-excitation data sets and their seeds.

    Attributes
    ----------
    train_seed, test_seed : int
        Seeds of the training and test references (not the default table's 1 and 2).
    amplitude : float
        Standard deviation of each joint's reference [rad].
    limit_margin : float
        Distance the references keep from the joint limits [rad].
    duration : float
        Seconds per set (50 s → 5,000 samples).
    """

    train_seed: int = 11
    test_seed: int = 12
    amplitude: float = 0.3
    limit_margin: float = 0.25
    duration: float = 50.0

    def learning_config(self) -> LearningConfig:
        """The :class:`LearningConfig` whose data sets these are (its training fields unused here)."""
        return LearningConfig(train_seed=self.train_seed, test_seed=self.test_seed, amplitude=self.amplitude,
                              amplitude_measure="std", limit_margin=self.limit_margin, duration=self.duration)


#: The wide data on the seeds docs/fidelity.md reports.
WIDE = WideData()


def wide_data(data: WideData, cache_dir: Path | None, progress: bool | None = None) -> tuple[InverseDynamicsDataset, InverseDynamicsDataset]:
    """The training and test sets of ``data`` (collected once, then read from ``cache_dir``)."""
    config = data.learning_config()
    return load_or_collect(config, "train", cache_dir, progress), load_or_collect(config, "test", cache_dir, progress)


@dataclass(frozen=True)
class Variant:
    """One way of training a GP model for the ablation (one thing changed against the baseline).

    Attributes
    ----------
    name : str
        Short label of the row.
    change : str
        What differs from the baseline, in words.
    kernel : {"gip", "se"}
    velocity : {"mpk", "products"}
        GIP's velocity part: the paper's MPK (:class:`~gpfl_drake.kernels.Quadratic`) or a free
        weight per monomial (:class:`~gpfl_drake.kernels.QuadraticProducts`).
    friction : bool
        GIP ``+`` :class:`~gpfl_drake.kernels.ViscousFriction`.
    subset_size, max_iterations, seed, per_output, noise_floor, candidates, selection_size, select_noise
        The search (:class:`~gpfl_drake.gp.TrainingOptions`); the defaults here are the previous
        default's single search (one candidate, no selection step).
    without_q1 : bool
        GIP without joint 1's position factor (the iiwa's first axis is vertical: its dynamics does not depend on q1).
    """

    name: str
    change: str
    kernel: str = "gip"
    velocity: str = "mpk"
    friction: bool = True
    subset_size: int = 500
    max_iterations: int = 200
    seed: int = 0
    per_output: bool = False
    noise_floor: float = 1e-8
    without_q1: bool = False
    candidates: int = 1
    selection_size: int | None = 0
    select_noise: bool = False

    def options(self) -> TrainingOptions:
        return TrainingOptions(subset_size=self.subset_size, max_iterations=self.max_iterations, seed=self.seed,
                               per_output=self.per_output, noise_floor=self.noise_floor, candidates=self.candidates,
                               selection_size=self.selection_size, select_noise=self.select_noise, verbose=False)


BASELINE = Variant("baseline", "previous default: GIP, MPK velocity kernel, L-BFGS 200 iterations, 500-point subset, seed 0")

#: The ablation's rows, in the order of the table.
ABLATION = (
    BASELINE,
    replace(BASELINE, name="subset seed 1", change="subset seed 1", seed=1),
    replace(BASELINE, name="subset seed 2", change="subset seed 2", seed=2),
    replace(BASELINE, name="1000 iterations", change="L-BFGS 1000 iterations (its end point, not the cap)", max_iterations=1000),
    replace(BASELINE, name="subset 1000", change="hyperparameters on 1000 points", subset_size=1000),
    replace(BASELINE, name="no friction", change="without the linear friction term", friction=False),
    replace(BASELINE, name="products", change="velocity kernel with a free weight per monomial q̇_d q̇_e", velocity="products"),
    replace(BASELINE, name="products, seed 1", change="free monomial weights, subset seed 1", velocity="products", seed=1),
    replace(BASELINE, name="per joint", change="one L-BFGS search per joint (200 iterations each)", per_output=True),
    replace(BASELINE, name="per joint, seed 1", change="one search per joint, subset seed 1", per_output=True, seed=1),
    replace(BASELINE, name="per joint, seed 2", change="one search per joint, subset seed 2", per_output=True, seed=2),
    replace(BASELINE, name="noise floor 1e-6", change="noise variance ≥ 1e-6 × mean τ² (was 1e-8)", noise_floor=1e-6),
    replace(BASELINE, name="noise floor 1e-5", change="noise variance ≥ 1e-5 × mean τ²", noise_floor=1e-5),
    replace(BASELINE, name="noise floor 1e-5, seed 1", change="noise floor 1e-5, subset seed 1", noise_floor=1e-5, seed=1),
    replace(BASELINE, name="noise floor 1e-5, seed 2", change="noise floor 1e-5, subset seed 2", noise_floor=1e-5, seed=2),
    replace(BASELINE, name="per joint, noise floor 1e-5", change="one search per joint and noise floor 1e-5", per_output=True, noise_floor=1e-5),
    replace(BASELINE, name="per joint, without q1", change="one search per joint; no position factor for q1 (vertical first axis)", per_output=True, without_q1=True),
    replace(BASELINE, name="per joint, without q1, seed 11", change="the same, subset seed 11 (the comparison's)", per_output=True, without_q1=True, seed=11),
    Variant("SE", "SE kernel, L-BFGS 200 iterations, 500-point subset, seed 0", kernel="se"),
    Variant("SE, seed 1", "SE kernel, subset seed 1", kernel="se", seed=1),
    Variant("SE, seed 2", "SE kernel, subset seed 2", kernel="se", seed=2),
)


#: Subset seeds of the spread study: the ablation's 0, 1, 2 and the comparison's 11 (its training seed).
SPREAD_SEEDS = (0, 1, 2, 11)


def _spread_variants() -> tuple[Variant, ...]:
    """The spread study's rows, for GIP and SE on every subset seed of :data:`SPREAD_SEEDS`: the
    previous default search (one per joint on one subset, its own noise), the default one
    (``LearningConfig``'s training fields: the noise chosen on a selection set of other points),
    and the default with two candidate searches chosen on the selection set."""
    d = LearningConfig()
    before = dict(per_output=True, subset_size=d.subset_size, max_iterations=d.max_iterations)
    after = dict(before, candidates=d.candidates, selection_size=d.selection_size, select_noise=d.select_noise)
    groups = [
        ("before", f"previous default: one search per joint on one {d.subset_size}-point subset, its own noise", before),
        ("default", f"default: one search per joint, its noise chosen on {d.selection_size} other points", after),
        ("2 candidates", f"two searches per joint on disjoint subsets, chosen with their noise on {d.selection_size} other points",
         dict(after, candidates=2)),
    ]
    # the previous default and the default for both kernels first, the costlier option last
    order = [(g, k) for k in ("gip", "se") for g in groups[:2]] + [(groups[2], k) for k in ("gip", "se")]
    return tuple(Variant(f"{kernel} {name}, seed {s}", text, kernel=kernel, seed=s, **fields)
                 for (name, text, fields), kernel in order for s in SPREAD_SEEDS)


#: The spread study's rows (:func:`_spread_variants`); ``python examples/fidelity.py --spread``.
SPREAD = _spread_variants()


def free_velocity_weights(n: int, X: np.ndarray, Y: np.ndarray) -> QuadraticProducts:
    """GIP's velocity part with a free weight per monomial ``q̇_d q̇_e`` (:class:`~gpfl_drake.kernels.QuadraticProducts`
    on the velocities of ``n`` joints), each weight initialized to an equal share of what
    :func:`~gpfl_drake.gp_model.make_kernel` gives the MPK: ``mean(y²) / 3`` over the monomials,
    divided by each monomial's mean square on ``X``."""
    velocity = QuadraticProducts(velocity_dims(n), Y.shape[0])
    p2 = velocity.features(torch.as_tensor(X)).square().mean(0).numpy() + 1e-12  # each monomial's mean square
    share = np.mean(Y**2, axis=1)[:, None] / 3.0 / (p2.size * p2)
    velocity.load_parameters({"weights": torch.as_tensor(np.log(share))})
    return velocity


def variant_kernel(variant: Variant, joint_types, X: np.ndarray, Y: np.ndarray) -> Kernel:
    """The kernel of an ablation row, with its initial hyperparameters: the library's
    (:func:`~gpfl_drake.gp_model.make_kernel`) for SE and for GIP's defaults, else a
    :class:`~gpfl_drake.kernels.GIP` composed from the library's parts with the row's velocity
    part (:func:`free_velocity_weights`) or without joint 1's position factor, plus the friction term."""
    if variant.velocity not in ("mpk", "products"):
        raise ValueError(f"Variant.velocity must be 'mpk' or 'products', got {variant.velocity!r}")
    kernel = make_kernel(variant.kernel, joint_types, X, Y, friction=variant.friction)
    if variant.kernel != "gip" or (variant.velocity == "mpk" and not variant.without_q1):
        return kernel
    gip, friction = gip_terms(kernel)
    velocity = free_velocity_weights(len(joint_types), X, Y) if variant.velocity == "products" else gip.vel
    positions = gip.pos[1:] if variant.without_q1 else gip.pos
    composed = GIP(gip.joint_types, gip.num_outputs, acceleration=gip.acc, velocity=velocity, positions=positions)
    return composed if friction is None else composed + friction


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:12]


@contextmanager
def _one_torch_thread():
    """Torch on one thread inside the block: an unconverged search's end point depends on the
    round-off of its sums, which depends on the thread count; one thread fixes it (and is the
    fastest setting for these sizes on a shared 2-core machine)."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def run_variant(variant: Variant, train: InverseDynamicsDataset, test: InverseDynamicsDataset) -> dict:
    """Train ``variant`` on ``train`` (hyperparameters on its subset, posterior on all points) and
    score it on ``test``, on one torch thread: ``{"nmse": [%] per joint, "wall_s", "cpu_s", ...}``."""
    with _one_torch_thread():
        return _run_variant(variant, train, test)


def _run_variant(variant: Variant, train: InverseDynamicsDataset, test: InverseDynamicsDataset) -> dict:
    X, Y = train.X, train.tau.T
    types = tuple(train.joint_types or ("revolute",) * train.num_joints)
    wall, cpu = time.perf_counter(), time.process_time()
    posterior, info = train_posterior(variant_kernel(variant, types, X, Y), X, Y, variant.options())
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    prediction = posterior.mean(test.X)
    return {"variant": asdict(variant), "nmse": nmse_percent(prediction, test.tau).tolist(), "wall_s": wall, "cpu_s": cpu,
            "iterations": info["iterations"], "converged": info["converged"], "nll_per_point": info["nll_per_point"],
            "num_points": int(X.shape[0])}


def run_ablation(data: WideData = WIDE, variants=ABLATION, cache_dir: Path | None = None, progress: bool | None = None) -> list[dict]:
    """Every row of ``variants`` on ``data`` (rows already in ``cache_dir`` are read, not retrained)."""
    train, test = wide_data(data, cache_dir, progress)
    rows = []
    with bar(len(variants), "ablation", progress, unit="row") as shown:
        for variant in variants:
            shown.set_postfix_str(variant.name)
            key = _digest({"data": asdict(data), "variant": asdict(variant), "version": __version__, "training": SEARCH_REVISION})
            path = Path(cache_dir) / f"ablation-{key}.json" if cache_dir else None
            if path is not None and path.is_file():
                row = json.loads(path.read_text())
            else:
                row = run_variant(variant, train, test)
                if path is not None:
                    path.write_text(json.dumps(row, indent=1))
            rows.append(row)
            shown.update(1)
    return rows


# -- the comparison: the library's defaults beside the paper and the peers --------------------------

#: The authors' GIP with friction (merlresearch/LIP4RobotInverseDynamics, ``m_ind_GIP_with_friction``)
#: on :data:`WIDE`'s data sets: their code run unmodified, outside this project, as docs/fidelity.md
#: describes (Adam lr 0.01, 1501 epochs, mini-batches of 100 on a 500-point subset, one noise per
#: joint, posterior on all 5,000 training points). nMSE [%] per joint on the test set.
AUTHORS_GIP_WIDE: dict | None = {
    "nmse": (0.1054, 0.0374, 0.1367, 0.1237, 0.0190, 0.0375, 0.0022),
    "train_cpu_s": 483.0,  # the seven joints' Adam runs, summed (one torch thread each)
    "settings": "m_ind_GIP_with_friction; inputs [cos q, sin q], [q̈, q̇, sign q̇, q̇_i q̇_j]; Adam lr 0.01, 1501 epochs, "
                "batches of 100 (in order) on 500 points drawn with numpy default_rng(0); one noise per joint from std(τ_j), "
                "sigma_n_num 1e-4; posterior on all 5,000 training points",
}

#: The fidelity study's targets, nMSE [%] per joint: the authors' GIP with friction and GPyTorch's
#: SE-ARD as tabulated on other seeds of wide-excitation data (not :data:`WIDE`'s).
FIDELITY_TARGETS = {
    "authors' GIP with friction": (0.022, 0.016, 0.025, 0.065, 0.014, 0.025, 0.002),
    "GPyTorch SE-ARD": (0.677, 0.409, 0.480, 0.764, 0.346, 0.408, 0.200),
}


def gpytorch_se_ard(train: InverseDynamicsDataset, test: InverseDynamicsDataset, subset_size: int = 500, iterations: int = 200,
                    seed: int = 0) -> dict | None:
    """GPyTorch's exact GP with an ARD SE kernel (``ScaleKernel(RBFKernel(ard_num_dims=3n))``), one
    per joint, on standardized inputs and targets: Adam (lr 0.05) for ``iterations`` steps on a
    ``subset_size``-point subset, then the posterior on all training points. None when GPyTorch is
    not installed (it is in the ``test`` extra). Returns ``{"nmse", "wall_s", "cpu_s"}``."""
    try:
        import gpytorch
        import torch
    except ImportError:
        return None
    integer(subset_size, "subset_size", minimum=2)
    integer(iterations, "iterations", minimum=1)
    X, T = train.X, train.tau
    mu, sd = X.mean(0), np.where(X.std(0) > 0, X.std(0), 1.0)
    Xt, Xq = torch.as_tensor((X - mu) / sd), torch.as_tensor((test.X - mu) / sd)
    idx = np.sort(np.random.default_rng(seed).choice(len(X), min(subset_size, len(X)), replace=False))

    class _SE(gpytorch.models.ExactGP):
        def __init__(self, x, y, likelihood):
            super().__init__(x, y, likelihood)
            self.mean_module = gpytorch.means.ZeroMean()
            self.covar_module = gpytorch.kernels.ScaleKernel(gpytorch.kernels.RBFKernel(ard_num_dims=x.shape[1]))

        def forward(self, x):
            return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))

    wall, cpu = time.perf_counter(), time.process_time()
    prediction = np.zeros_like(test.tau)
    for j in range(T.shape[1]):
        scale = T[:, j].std() if T[:, j].std() > 0 else 1.0
        y = torch.as_tensor(T[:, j] / scale)
        likelihood = gpytorch.likelihoods.GaussianLikelihood()
        model = _SE(Xt[idx], y[idx], likelihood).double()
        model.train(), likelihood.train()
        optimizer = torch.optim.Adam(model.parameters(), lr=0.05)
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(likelihood, model)
        for _ in range(iterations):
            optimizer.zero_grad()
            loss = -mll(model(Xt[idx]), y[idx])
            loss.backward()
            optimizer.step()
        model.set_train_data(Xt, y, strict=False)
        model.eval(), likelihood.eval()
        with torch.no_grad(), gpytorch.settings.fast_computations(False, False, False):
            prediction[:, j] = model(Xq).mean.numpy() * scale
    return {"nmse": nmse_percent(prediction, test.tau).tolist(), "wall_s": time.perf_counter() - wall, "cpu_s": time.process_time() - cpu,
            "settings": {"subset_size": subset_size, "iterations": iterations, "seed": seed, "optimizer": "Adam lr 0.05"}}


def run_fidelity(data: WideData = WIDE, cache_dir: Path | None = None, progress: bool | None = None, gpytorch: bool = True,
                 training: dict | None = None) -> dict:
    """The nMSE table on ``data``: SE and GIP with the library's defaults (``LearningConfig``'s
    training fields, which are :func:`~gpfl_drake.gp_model.train_inverse_dynamics`'s), GPyTorch's
    SE-ARD (trained here when installed and ``gpytorch``), the authors' GIP (measured, :data:`AUTHORS_GIP_WIDE`)
    and the paper's table. ``training``: LearningConfig training fields to override (small tests).

    Returns a JSON-able dict: ``rows`` (label → nMSE [%] per joint), ``seconds`` (label → training
    wall and CPU seconds), ``data`` and ``training`` settings.
    """
    config = replace(data.learning_config(), **(training or {}))
    with _one_torch_thread():
        models, evaluations, train = run_learning(config, ("se", "gip"), cache_dir, progress)
    rows = {"ours, GIP": evaluations["gip"]["nmse"].tolist(), "ours, SE": evaluations["se"]["nmse"].tolist()}
    seconds = {f"ours, {k.upper()}": {"wall_s": m.info.get("train_seconds"), "cpu_s": m.info.get("train_cpu_seconds"), "search_s": m.info.get("seconds")}
               for k, m in models.items()}
    if AUTHORS_GIP_WIDE is not None and config.train_seed == WIDE.train_seed and config.test_seed == WIDE.test_seed:
        rows["authors' GIP with friction (measured, same data)"] = list(AUTHORS_GIP_WIDE["nmse"])
    if gpytorch:
        _, test = wide_data(data, cache_dir, progress)
        settings = {"subset_size": min(config.subset_size, len(train)), "seed": 0}
        path = Path(cache_dir) / f"gpytorch-se-ard-{_digest({'data': asdict(data), **settings, 'version': __version__})}.json" if cache_dir else None
        if path is not None and path.is_file():
            peer = json.loads(path.read_text())
        else:
            with _one_torch_thread():
                peer = gpytorch_se_ard(train, test, **settings)
            if path is not None and peer is not None:
                path.write_text(json.dumps(peer, indent=1))
        if peer is not None:
            rows["GPyTorch SE-ARD (trained here)"] = peer["nmse"]
            seconds["GPyTorch SE-ARD (trained here)"] = {"wall_s": peer["wall_s"], "cpu_s": peer["cpu_s"]}
    rows.update({f"paper, {k.upper()} (PyBullet iiwa, other data)": list(v) for k, v in PAPER_NMSE.items()})
    return {"rows": rows, "seconds": seconds, "data": asdict(data), "training": {k: getattr(config, k) for k in ("subset_size", "max_iterations", "friction")},
            "targets": {k: list(v) for k, v in FIDELITY_TARGETS.items()}}


def nmse_markdown(rows: dict, precision: int = 4) -> str:
    """``{label: nMSE per joint}`` as a markdown table."""
    n = len(next(iter(rows.values())))
    lines = ["| model | " + " | ".join(f"τ{j + 1}" for j in range(n)) + " |", "|---|" + "---|" * n]
    lines += [f"| {label} | " + " | ".join(f"{x:.{precision}f}" for x in values) + " |" for label, values in rows.items()]
    return "\n".join(lines)


def ablation_markdown(rows: list[dict]) -> str:
    """The ablation's rows (:func:`run_ablation`) as a markdown table with their training times."""
    n = len(rows[0]["nmse"])
    lines = ["| row | what changed | " + " | ".join(f"τ{j + 1}" for j in range(n)) + " | train wall [s] | train CPU [s] |",
             "|---|---|" + "---|" * (n + 2)]
    for r in rows:
        v = r["variant"]
        lines.append(f"| {v['name']} | {v['change']} | " + " | ".join(f"{x:.3f}" for x in r["nmse"]) + f" | {r['wall_s']:.0f} | {r['cpu_s']:.0f} |")
    return "\n".join(lines)


def spread_markdown(rows: list[dict]) -> str:
    """The spread study's rows (:func:`run_ablation` on :data:`SPREAD`): per kernel and search, the
    test nMSE of every subset seed, the largest and smallest per joint and their ratio, and the
    mean training CPU seconds."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        v = r["variant"]
        groups.setdefault((v["kernel"], v["name"].split(",")[0].split(" ", 1)[1]), []).append(r)
    n = len(rows[0]["nmse"])
    lines = ["| kernel | search | subset seed | " + " | ".join(f"τ{j + 1}" for j in range(n)) + " | train CPU [s] |",
             "|---|---|---|" + "---|" * (n + 1)]
    for (kernel, search), members in groups.items():
        values = np.array([m["nmse"] for m in members])
        for m in members:
            lines.append(f"| {kernel.upper()} | {search} | {m['variant']['seed']} | " + " | ".join(f"{x:.4f}" for x in m["nmse"])
                         + f" | {m['cpu_s']:.0f} |")
        lines.append(f"| {kernel.upper()} | {search} | **largest** | " + " | ".join(f"{x:.4f}" for x in values.max(0)) + " | |")
        lines.append(f"| {kernel.upper()} | {search} | largest / smallest | " + " | ".join(f"{x:.1f}" for x in values.max(0) / values.min(0))
                     + f" | mean {np.mean([m['cpu_s'] for m in members]):.0f} |")
    return "\n".join(lines)


def write_fidelity_report(out: Path, comparison: dict | None = None, ablation: list[dict] | None = None,
                          spread: list[dict] | None = None) -> list[Path]:
    """``fidelity.json`` and ``fidelity.md`` in ``out`` (what was run of the three)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    record, text = {"library_version": __version__}, []
    if comparison is not None:
        record["comparison"] = comparison
        text += ["## nMSE [%] on wide-excitation data", "", nmse_markdown(comparison["rows"]), ""]
    if ablation is not None:
        record["ablation"] = ablation
        text += ["## Ablation (GIP unless the row says SE)", "", ablation_markdown(ablation), ""]
    if spread is not None:
        record["spread"] = spread
        text += ["## Spread over subset seeds", "", spread_markdown(spread), ""]
    paths = [out / "fidelity.json", out / "fidelity.md"]
    paths[0].write_text(json.dumps(record, indent=1, default=str))
    paths[1].write_text("\n".join(text))
    return paths
