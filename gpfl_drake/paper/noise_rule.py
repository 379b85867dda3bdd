"""Each joint's noise by marginal likelihood (the default) against the noise that predicts
held-out runs of the training trajectory (``TrainingOptions(noise_rule="blocks")``), on several
data sets.

On noise-free data with central-difference accelerations, the marginal likelihood sets each
joint's noise variance far below the error a posterior on all points then makes on a new
trajectory: the accelerations' error is smooth in time, and the posterior follows it. The
``"blocks"`` rule holds out runs of consecutive samples (:func:`gpfl_drake.gp.held_out_blocks`)
and takes the noise whose posterior on the rest predicts them best; the kernel is the same.

The sets (:data:`NOISE_SETS`): the wide data of :mod:`gpfl_drake.paper.fidelity` on two seed pairs,
the default data on two seed pairs, and, when given, a peer's wide data set of npz files
(:func:`peer_sets`). For each set and each velocity kernel (GIP's MPK, and the free weight per
monomial of the authors' GIP), one search; the two rules' noises then give two posteriors on all
training points, scored on the set's test data. Rows are kept in a JSON file and read back.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from gpfl_drake import __version__
from gpfl_drake.app.learning import LearningConfig, load_or_collect
from gpfl_drake.data import InverseDynamicsDataset
from gpfl_drake.gp import SEARCH_REVISION, GPPosterior, TrainingOptions, train_posterior
from gpfl_drake.metrics import nmse_percent
from gpfl_drake.paper.fidelity import BASELINE, WideData, _digest, _one_torch_thread, variant_kernel, wide_data
from gpfl_drake.progress import bar

#: The data sets: name → the settings that make them (a WideData or a LearningConfig).
NOISE_SETS = {
    "wide, seeds 11/12": WideData(),
    "wide, seeds 13/14": WideData(train_seed=13, test_seed=14),
    "default, seeds 1/2": LearningConfig(),
    "default, seeds 3/4": LearningConfig(train_seed=3, test_seed=4),
}
#: The velocity kernels compared: GIP's MPK, and a free weight per monomial q̇_d q̇_e.
VELOCITIES = ("mpk", "products")
#: The authors' GIP with friction (merlresearch/LIP4RobotInverseDynamics, ``m_ind_GIP_with_friction``,
#: their code unmodified, outside this project) on the peer data set's files: Adam lr 0.01, batches
#: of 100 shuffled, 1501 epochs on every 10th training sample (500 points), sigma_n_num 2e-4, no
#: output normalisation, then the exact posterior on all 5,000 training points; float64, one thread.
#: nMSE [%] per joint on its 5,000 test samples.
AUTHORS_GIP_PEER = (0.0221, 0.0159, 0.0250, 0.0642, 0.0143, 0.0253, 0.0019)
#: The arrays a peer's npz file must hold, each [N, n].
PEER_ARRAYS = ("q", "v", "vdot", "tau")


def peer_sets(folder, train: str = "wide_train.npz", test: str = "wide_test.npz") -> tuple[InverseDynamicsDataset, InverseDynamicsDataset]:
    """A peer's training and test sets from npz files in ``folder`` (read with ``allow_pickle=False``):
    arrays ``q, v, vdot, tau`` [N, n] and ``joint_names`` [n]; every joint revolute. A missing
    file or array, or arrays of other shapes, raise ValueError naming the file and the array."""
    sets = []
    for name in (train, test):
        path = Path(folder) / name
        if not path.is_file():
            raise ValueError(f"peer data: no file {path}")
        try:
            with np.load(path, allow_pickle=False) as z:
                missing = [a for a in (*PEER_ARRAYS, "joint_names") if a not in z.files]
                if missing:
                    raise ValueError(f"no array {', '.join(missing)} (it has {', '.join(sorted(z.files))})")
                arrays = {a: np.asarray(z[a], dtype=float) for a in PEER_ARRAYS}
                names = tuple(str(x) for x in z["joint_names"])
        except (OSError, ValueError, TypeError) as exc:  # not an npz file, pickled objects, non-numbers
            raise ValueError(f"peer data {path}: {exc}") from None
        shape = arrays["q"].shape
        for a, value in arrays.items():
            if value.ndim != 2 or value.shape != shape or shape[1] != len(names):
                raise ValueError(f"peer data {path}: array {a} has shape {value.shape}, expected [N, {len(names)}] like q {shape}")
        sets.append(InverseDynamicsDataset(arrays["q"], arrays["v"], arrays["vdot"], arrays["tau"], 0.01, names,
                                           joint_types=("revolute",) * len(names), meta={"source": str(path)}))
    return sets[0], sets[1]


def _collect(settings, cache_dir, progress):
    if isinstance(settings, WideData):
        return wide_data(settings, cache_dir, progress)
    return load_or_collect(settings, "train", cache_dir, progress), load_or_collect(settings, "test", cache_dir, progress)


def compare_rules(train: InverseDynamicsDataset, test: InverseDynamicsDataset, velocity: str = "mpk",
                  options: TrainingOptions | None = None) -> dict:
    """One search with ``options`` (default ``LearningConfig()``'s, one torch thread), then each
    joint's noise by both rules; nMSE [%] of both posteriors on ``test``, the noises, the held-out
    error, and the time the held-out rule added."""
    options = replace(LearningConfig().training_options() if options is None else options, verbose=False)
    X, Y = train.X, train.tau.T
    types = tuple(train.joint_types or ("revolute",) * train.num_joints)
    with _one_torch_thread():
        kernel = variant_kernel(replace(BASELINE, velocity=velocity), types, X, Y)
        start = time.perf_counter()
        blocks, info = train_posterior(kernel, X, Y, replace(options, noise_rule="blocks"))
        wall = time.perf_counter() - start
        likelihood = GPPosterior(blocks.kernel, X, Y, np.asarray(info["likelihood_noise_var"]))
        nmse = {rule: nmse_percent(post.mean(test.X), test.tau).tolist() for rule, post in (("likelihood", likelihood), ("blocks", blocks))}
    var = train.tau.var(axis=0)
    return {"nmse": nmse, "noise_over_variance": {"likelihood": (np.asarray(info["likelihood_noise_var"]) / var).tolist(),
                                                  "blocks": (np.asarray(blocks.noise_var).ravel() / var).tolist()},
            "held_out_nmse": [100 * e for e in info["held_out_nmse"]], "train_wall_s": wall, "num_points": len(train)}


def run_noise_rules(sets: dict, path, velocities=VELOCITIES, cache_dir: Path | None = None, progress: bool | None = None) -> dict:
    """:func:`compare_rules` for every set (name → WideData, LearningConfig or a ``(train, test)``
    pair) and velocity kernel; rows read from and written to the JSON file ``path`` (a row is kept
    while its settings, the search's revision and the library's version are the same)."""
    path = Path(path)
    record = json.loads(path.read_text()) if path.is_file() else {}
    with bar(len(sets) * len(velocities), "noise rules", progress, unit="row") as shown:
        for name, settings in sets.items():
            data = None
            for velocity in velocities:
                shown.set_postfix_str(f"{name}, {velocity}")
                described = asdict(settings) if isinstance(settings, (WideData, LearningConfig)) else \
                    {"source": [d.meta.get("source") for d in settings], "points": [len(d) for d in settings]}
                key = _digest({"set": described, "velocity": velocity, "version": __version__, "training": SEARCH_REVISION,
                               "options": LearningConfig().training_options().key()})
                row = record.get(name, {}).get(velocity)
                if row is None or row.get("key") != key:
                    data = data or (settings if isinstance(settings, tuple) else _collect(settings, cache_dir, progress))
                    row = {"key": key, **compare_rules(*data, velocity)}
                    record.setdefault(name, {})[velocity] = row
                    path.parent.mkdir(parents=True, exist_ok=True)
                    path.write_text(json.dumps(record, indent=1))
                shown.update(1)
    return record


def noise_rule_markdown(record: dict, peers: dict | None = None) -> str:
    """nMSE [%] per joint: each set and velocity kernel under both rules, a peer's row (``{set name:
    (label, nMSE)}``) below its set's."""
    lines = []
    for name, rows in record.items():
        n = len(next(iter(rows.values()))["nmse"]["likelihood"])
        if not lines:
            lines = ["| data | velocity kernel | noise | " + " | ".join(f"τ{j + 1}" for j in range(n)) + " |", "|---|---|---|" + "---|" * n]
        for velocity, row in rows.items():
            kind = {"mpk": "MPK (GIP's)", "products": "a weight per q̇_d q̇_e"}.get(velocity, velocity)
            for rule, label in (("likelihood", "likelihood (default)"), ("blocks", "held-out runs")):
                cells = [f"{v:.4f}" for v in row["nmse"][rule]]
                lines.append(f"| {name} | {kind} | {label} | " + " | ".join(cells) + " |")
        if peers and name in peers:
            label, values = peers[name]
            lines.append(f"| {name} | {label} | | " + " | ".join(f"{v:.4f}" for v in values) + " |")
    return "\n".join(lines)
