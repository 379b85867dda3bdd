"""LIP against GIP on the same data: torque nMSE per joint, the inertia matrix and gravity against
Drake's, at several training-set sizes (data efficiency).

The data are the default learning table's (the paper's protocol, training seed 1, test seed 2:
:class:`~gpfl_drake.app.learning.LearningConfig`). For each size ``N`` a random ``N``-point
subset of the training set (drawn with the study's seed) trains both models:

- GIP with the library's defaults (:class:`~gpfl_drake.app.learning.LearningConfig`'s training
  fields: hyperparameters on a subset of up to 500 points, each joint's noise chosen on the other
  points, the friction term), posterior on all ``N`` points;
- LIP (:mod:`gpfl_drake.lip_model`): hyperparameters by L-BFGS on the joint marginal likelihood of
  a ``lip_subset``-point subset (its Gram matrix is ``7 × lip_subset`` square), posterior on all
  ``N`` points (``7N`` square).

Scored on the test set: nMSE [%] per joint; on ``states`` test states: the inertia matrix's
relative Frobenius error against Drake's ``M(q)`` (median and 90th percentile), its largest
asymmetry, how many are positive definite, and gravity's relative error against Drake's
``τ_g(q)`` (median). LIP's ``M̂`` comes from its kinetic energy, GIP's from eq. 9. Models are
cached as model files, keyed by everything that makes them.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from gpfl_drake import __version__
from gpfl_drake.app.learning import LearningConfig, load_or_collect
from gpfl_drake.experiments import TrackingConfig
from gpfl_drake.gp import SEARCH_REVISION, TrainingOptions
from gpfl_drake.gp_model import GPInverseDynamics, ModelFileError, train_inverse_dynamics
from gpfl_drake.metrics import nmse_percent, tracking_metrics
from gpfl_drake.paper.study import run_study
from gpfl_drake.plant import ExactInverseDynamics, make_controller_plant, plant_fingerprint
from gpfl_drake.plotting import figure, save
from gpfl_drake.validation import integer


@dataclass(frozen=True)
class LIPStudy:
    """The settings of :func:`run_lip_study`."""

    sizes: tuple = (500, 1000)
    lip_subset: int = 200
    lip_iterations: int = 100
    seed: int = 0
    states: int = 1000

    def __post_init__(self):
        sizes = tuple(integer(s, "LIPStudy.sizes", minimum=2) for s in self.sizes)
        if not sizes:
            raise ValueError("LIPStudy.sizes must name at least one training-set size")
        object.__setattr__(self, "sizes", sizes)
        integer(self.lip_subset, "LIPStudy.lip_subset", minimum=2)
        integer(self.lip_iterations, "LIPStudy.lip_iterations", minimum=1)
        integer(self.seed, "LIPStudy.seed", minimum=0)
        integer(self.states, "LIPStudy.states", minimum=1)


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _options(kernel: str, study: LIPStudy, config: LearningConfig, size: int, verbose: bool) -> TrainingOptions:
    if kernel == "lip":
        return TrainingOptions(subset_size=min(study.lip_subset, size), max_iterations=study.lip_iterations, seed=study.seed,
                               selection_size=0, verbose=verbose)
    return replace(config.training_options(), subset_size=min(config.subset_size, size), verbose=verbose)


def _model(kernel: str, study: LIPStudy, config: LearningConfig, train, size: int, cache_dir, progress):
    """The ``kernel`` model of the study's ``size``-point subset, from the cache when there."""
    data = train.sample(size, study.seed)
    options = _options(kernel, study, config, size, progress is not False)
    key = _digest({"kernel": kernel, "size": size, "seed": study.seed, "options": options.key(),
                   "data": config.data_key("train"), "friction": config.friction, "search": SEARCH_REVISION, "version": __version__})
    path = Path(cache_dir) / "lip_study" / f"model-{kernel}-{size}-{key}.npz" if cache_dir else None
    if path is not None and path.is_file():
        try:
            return GPInverseDynamics.load(path, expected_fingerprint=train.plant_fingerprint)
        except ModelFileError:
            pass
    start = time.perf_counter()
    model = train_inverse_dynamics(data, kernel, options=options, friction=config.friction)
    model.info["train_seconds"] = time.perf_counter() - start
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        model.save(path)
    return model


def _inertia(model, Q: np.ndarray) -> np.ndarray:
    if model.kernel_name == "lip":
        return model.inertia_from_kinetic_energy(Q)
    zero = np.zeros(Q.shape[1])
    return np.stack([model.components(q, zero).M for q in Q])


def score(model, test, exact: ExactInverseDynamics, states: np.ndarray) -> dict:
    """The study's scores of ``model`` on ``test`` and its rows ``states``."""
    start = time.perf_counter()
    nmse = nmse_percent(model.predict(test.q, test.v, test.vdot), test.tau)
    predict_s = time.perf_counter() - start
    Q = test.q[states]
    M_hat = _inertia(model, Q)
    zero = np.zeros_like(Q)
    g_hat = model.predict(Q, zero, zero)
    errors, gravity = [], []
    for k, q in enumerate(Q):
        truth = exact.components(q, zero[k])
        errors.append(np.linalg.norm(M_hat[k] - truth.M) / np.linalg.norm(truth.M))
        gravity.append(np.linalg.norm(g_hat[k] - truth.g) / np.linalg.norm(truth.g))
    asymmetry = np.abs(M_hat - np.swapaxes(M_hat, 1, 2)).max()
    definite = int(sum(np.linalg.eigvalsh(0.5 * (M + M.T)).min() > 0 for M in M_hat))
    return {"nmse": nmse.tolist(), "inertia_error_median": float(np.median(errors)), "inertia_error_p90": float(np.percentile(errors, 90)),
            "inertia_asymmetry_max": float(asymmetry), "positive_definite": definite, "states": int(len(Q)),
            "gravity_error_median": float(np.median(gravity)), "predict_test_s": predict_s,
            "train_s": model.info.get("train_seconds"), "search_s": model.info.get("seconds")}


def run_lip_study(study: LIPStudy = LIPStudy(), cache_dir: Path | None = None, progress: bool | None = None,
                  config: LearningConfig | None = None) -> dict:
    """LIP and GIP at each of ``study.sizes`` (see the module docstring); a JSON-able dict.
    ``config``: the data and GIP's training (default :class:`~gpfl_drake.app.learning.LearningConfig`'s)."""
    if not isinstance(study, LIPStudy):
        raise TypeError(f"study must be a LIPStudy, got {study!r}")
    config = LearningConfig() if config is None else config
    train = load_or_collect(config, "train", cache_dir, progress)
    test = load_or_collect(config, "test", cache_dir, progress)
    too_big = [s for s in study.sizes if s > len(train)]
    if too_big:
        raise ValueError(f"LIPStudy.sizes {too_big} exceed the {len(train)} training samples")
    exact = ExactInverseDynamics(make_controller_plant(config.plant))
    if train.plant_fingerprint != plant_fingerprint(exact.plant):
        raise ValueError("the training data were not collected on the default robot")
    states = np.sort(np.random.default_rng(study.seed).choice(len(test), min(study.states, len(test)), replace=False))
    rows = []
    for size in study.sizes:
        for kernel in ("gip", "lip"):
            model = _model(kernel, study, config, train, size, cache_dir, progress)
            rows.append({"kernel": kernel, "size": size, **score(model, test, exact, states)})
    return {"study": asdict(study), "data": {"train_seed": config.train_seed, "test_seed": config.test_seed, "test_points": len(test)},
            "rows": rows, "library_version": __version__}


def run_lip_tracking(study: LIPStudy = LIPStudy(), seeds=(0, 1, 2, 3), cache_dir: Path | None = None, progress: bool | None = None,
                     config: LearningConfig | None = None, base: TrackingConfig = TrackingConfig()) -> dict:
    """GP-FL and GP-FL-DCE with the study's LIP and GIP models of each size (from the cache, or
    trained), both experiments, reference ``seeds``, beside exact FL (the paper's study,
    :func:`~gpfl_drake.paper.study.run_study`): per run, whether it failed and the worst joint's max
    |e| for t > 1 s. A JSON-able dict."""
    if not isinstance(study, LIPStudy):
        raise TypeError(f"study must be a LIPStudy, got {study!r}")
    seeds = tuple(integer(s, "seeds", minimum=0) for s in seeds)
    config = LearningConfig() if config is None else config
    train = load_or_collect(config, "train", cache_dir, progress)
    rows = []
    for size in study.sizes:
        models = {kernel: _model(kernel, study, config, train, size, cache_dir, progress) for kernel in ("lip", "gip")}
        for seed in seeds:
            runs = run_study(models, ("GP-FL", "GP-FL-DCE"), base=replace(base, seed=seed), progress=progress)
            for experiment, results in runs.items():
                for label, result in results.items():
                    if result.kernel is None and size != study.sizes[0]:
                        continue  # exact FL once per seed
                    m = tracking_metrics(result.t, result.error, result.tau)
                    worst = max((x for x in m["max_error_after"] if x is not None), default=float("nan"))
                    rows.append({"size": None if result.kernel is None else size, "seed": seed, "experiment": experiment, "label": label,
                                 "failed": m["failed"], "failure_time": m["failure_time"], "max_error_after_deg": float(np.degrees(worst)),
                                 "realtime_factor": result.realtime_factor})
    return {"study": asdict(study), "seeds": list(seeds), "duration": base.duration, "rows": rows, "library_version": __version__}


def tracking_markdown(result: dict) -> str:
    """Per model size and controller, per experiment: failed runs and the worst seed's max |e| [°] for t > 1 s."""
    groups: dict[tuple, list] = {}
    for r in result["rows"]:
        groups.setdefault((r["size"] or 0, r["label"], r["experiment"]), []).append(r)
    experiments = list(dict.fromkeys(r["experiment"] for r in result["rows"]))
    lines = ["| N | controller | " + " | ".join(f"{e}: failed / worst max \\|e\\| [°]" for e in experiments) + " |",
             "|---|---|" + "---|" * len(experiments)]
    for size, label in sorted({(k[0], k[1]) for k in groups}):
        cells = []
        for e in experiments:
            runs = groups.get((size, label, e), [])
            cells.append(f"{sum(r['failed'] for r in runs)} of {len(runs)} / {max(r['max_error_after_deg'] for r in runs):.3f}")
        lines.append(f"| {f'{size:,}' if size else '–'} | {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def lip_markdown(result: dict) -> str:
    """The study's table: nMSE per joint, then the inertia and gravity scores, per size and kernel."""
    rows = result["rows"]
    n = len(rows[0]["nmse"])
    lines = ["| N | model | " + " | ".join(f"τ{j + 1}" for j in range(n)) + " | M̂ error median / p90 | max asymmetry | PD | ĝ error median |",
             "|---|---|" + "---|" * (n + 4)]
    for r in rows:
        lines.append(f"| {r['size']:,} | {r['kernel'].upper()} | " + " | ".join(f"{x:.4f}" for x in r["nmse"])
                     + f" | {r['inertia_error_median']:.2e} / {r['inertia_error_p90']:.2e} | {r['inertia_asymmetry_max']:.1e}"
                     + f" | {r['positive_definite']} of {r['states']} | {r['gravity_error_median']:.2e} |")
    return "\n".join(lines)


def lip_figure(result: dict, path) -> Path:
    """nMSE per joint and the inertia matrix's median error against the training-set size, per kernel."""
    rows = result["rows"]
    fig, (left, right) = figure(ncols=2, figsize=(10, 3.6))
    n = len(rows[0]["nmse"])
    for kernel, style in (("gip", "--"), ("lip", "-")):
        mine = [r for r in rows if r["kernel"] == kernel]
        sizes = [r["size"] for r in mine]
        for j in range(n):
            left.plot(sizes, [r["nmse"][j] for r in mine], style, marker="o", color=f"C{j}", label=f"{kernel.upper()} τ{j + 1}" if kernel == "lip" else None)
        right.plot(sizes, [r["inertia_error_median"] for r in mine], style, marker="o", color="k", label=kernel.upper())
    left.set(xscale="log", yscale="log", xlabel="training points N", ylabel="test nMSE [%]", title="torque (LIP solid, GIP dashed)")
    left.legend(fontsize=7, ncol=2)
    right.set(xscale="log", yscale="log", xlabel="training points N", ylabel="median ‖M̂ − M‖_F / ‖M‖_F", title="inertia matrix")
    right.legend()
    for ax in (left, right):
        ax.grid(alpha=0.3, which="both")
    return save(fig, path)


def write_lip_report(out: Path, result: dict | None = None, figure_path: Path | None = None, tracking: dict | None = None,
                     name: str = "lip", data: str = "default data") -> list[Path]:
    """``<name>.json``, ``<name>.md`` and the figure (``<name>.png`` in ``out`` unless
    ``figure_path``) of the comparison on ``data`` (its title); ``lip_tracking.json`` and
    ``lip_tracking.md`` of the tracking runs."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    if result is not None:
        paths += [out / f"{name}.json", out / f"{name}.md", Path(figure_path) if figure_path else out / f"{name}.png"]
        paths[0].write_text(json.dumps(result, indent=1))
        paths[1].write_text(f"## LIP against GIP, {data}\n\n" + lip_markdown(result) + "\n")
        lip_figure(result, paths[2])
    if tracking is not None:
        paths += [out / "lip_tracking.json", out / "lip_tracking.md"]
        paths[-2].write_text(json.dumps(tracking, indent=1))
        paths[-1].write_text("## Tracking with LIP and GIP models\n\n" + tracking_markdown(tracking) + "\n")
    return paths
