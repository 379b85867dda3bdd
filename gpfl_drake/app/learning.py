"""Learning, as every study does it: the data protocol and training settings (:class:`LearningConfig`),
collect → train → evaluate (:func:`run_learning`, the paper's Section V-A), and the file cache of
data sets and models with its keys.

Status lines go to the ``logging`` logger of this module (the command lines show them at INFO).
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
import warnings
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np

from gpfl_drake import __version__
from gpfl_drake.collection import CollectionConfig, collect_dataset
from gpfl_drake.data import DataFileError, InverseDynamicsDataset
from gpfl_drake.gp import NOISE_RULES, SEARCH_REVISION, TrainingOptions, options_key
from gpfl_drake.gp_model import FILE_KERNELS, KERNELS, GPInverseDynamics, ModelFileError, train_inverse_dynamics
from gpfl_drake.kernels import gip_terms
from gpfl_drake.lip_model import DEFAULT_OPTIONS as LIP_OPTIONS
from gpfl_drake.metrics import nmse_percent
from gpfl_drake.plant import PlantOptions, joint_names, make_controller_plant, plant_fingerprint
from gpfl_drake.validation import integer

log = logging.getLogger(__name__)


#: Revision of the excitation's construction in the cache keys (2: each joint's room measured below
#: and above the centre, not the nearer side's room on both).
EXCITATION = 2


@dataclass(frozen=True)
class LearningConfig:
    """Settings of the learning experiment.

    The data protocol is the paper's (PD 1500/80 on 1 Hz low-pass noise around q0, 50 s at 1 kHz,
    every 10th sample) with the excitation's size chosen by a rule, as the paper does not state it:
    **the training positions cover, on every joint, the range of positions that the study's
    references visit** (``q0 + 0.165 t sin(2π F_j t)`` over 5 s, reference seeds 0-3), except
    within ``limit_margin`` of a joint limit; the amplitude is the smallest multiple of 0.05 rad
    that does so (:func:`gpfl_drake.paper.study.covering_amplitude`, :mod:`gpfl_drake.coverage`):
    1.1 rad peak for the training seeds 1 and 2, 1.05 for 3. The references reach 0.79-0.82 rad
    from q0 on every joint; the 1 Hz excitation's speeds (3-6 rad/s) stay below the references'
    (up to 13 rad/s): positions are the rule, speeds are reported (docs/results.md). The narrow
    protocol, ±0.3 rad peak 0.2 rad from the limits, is ``amplitude=0.3, limit_margin=0.2``.

    The data defaults are :class:`~gpfl_drake.collection.CollectionConfig`'s and the training
    defaults :class:`~gpfl_drake.gp.TrainingOptions`', stated there once.

    Attributes
    ----------
    train_seed, test_seed : int
        Seeds of the training and test references (two different data sets, as in the paper).
    duration : float
        Seconds per data set (50 s → 5,000 samples after down-sampling by 10).
    torque_noise_std : float
        Torque measurement noise [N·m] added to both sets.
    amplitude : float
        Size of the random reference's excursion from the nominal configuration [rad]: see
        ``amplitude_measure``. Default 1.1 rad peak, chosen by the data protocol's rule (above).
    amplitude_measure : {"peak", "std"}
        ``amplitude`` is the largest excursion or the standard deviation
        (:class:`~gpfl_drake.collection.CollectionConfig`). Default ``"peak"``.
    limit_margin : float or None
        Distance the reference keeps from the joint limits [rad]; None: the robot's (0.1 rad on the
        shipped robots: on the iiwa 14 the paper's reference comes within 0.108 rad of joint 4's
        lower limit, reference seed 2, so a wider margin would leave positions it visits out of the
        data; the arm itself, which lags the excitation by up to 0.17 rad, stays 0.07 rad clear of
        every limit in the default data).
    subset_size : int
        Points for the marginal-likelihood search (the posterior uses all of them).
    max_iterations : int
        L-BFGS iterations of the search (of each joint's search, with ``per_output``).
    per_output : bool
        One hyperparameter search per joint (:class:`~gpfl_drake.gp.TrainingOptions`).
    candidates, selection_size, select_noise, noise_rule
        Searches per joint on disjoint subsets (default 1), the selection set of other training
        points (default 1000) on which each joint's noise is chosen by marginal likelihood (and the
        search, with several), or each joint's noise from held-out runs of the data
        (``noise_rule="blocks"``), :class:`~gpfl_drake.gp.TrainingOptions`; docs/fidelity.md.
    friction : bool
        GIP and LIP with the linear viscous-friction term.
    lip_points, lip_subset, lip_iterations : int
        The LIP model (:mod:`gpfl_drake.lip_model`, one GP over all joints): its posterior on
        ``lip_points`` training points drawn at random with the training seed (all of them when the
        set is smaller), its hyperparameters by ``lip_iterations`` L-BFGS iterations on a
        ``lip_subset``-point subset of those. LIP's Gram matrix is ``n · lip_points`` square (the
        whole 5,000-point set: 9.8 GB for 7 joints) and its control step grows with the points
        (benchmarks/README.md, LIP on the control step: 500 keep the 1 kHz step's p99 under 0.5 ms,
        5,000 do not). The per-joint search fields above (``subset_size`` to
        ``select_noise``) do not apply to LIP. Default 500 points, and the search of
        :data:`gpfl_drake.lip_model.DEFAULT_OPTIONS` (docs/fidelity.md, LIP against GIP).
    plant : PlantOptions
        The robot (``plant.robot``) and its modelling options.
    """

    train_seed: int = 1
    test_seed: int = 2
    duration: float = CollectionConfig.duration
    torque_noise_std: float = CollectionConfig.torque_noise_std
    amplitude: float = CollectionConfig.amplitude
    amplitude_measure: str = CollectionConfig.amplitude_measure
    limit_margin: float | None = CollectionConfig.limit_margin
    subset_size: int = TrainingOptions.subset_size
    max_iterations: int = TrainingOptions.max_iterations
    per_output: bool = TrainingOptions.per_output
    candidates: int = TrainingOptions.candidates
    selection_size: int = TrainingOptions.selection_size
    select_noise: bool = TrainingOptions.select_noise
    noise_rule: str = TrainingOptions.noise_rule
    friction: bool = True
    lip_points: int = 500
    lip_subset: int = LIP_OPTIONS.subset_size
    lip_iterations: int = LIP_OPTIONS.max_iterations
    plant: PlantOptions = PlantOptions()

    def __post_init__(self):
        if not isinstance(self.plant, PlantOptions):
            raise TypeError(f"LearningConfig.plant must be a PlantOptions, got {self.plant!r}")
        if self.limit_margin is None:
            object.__setattr__(self, "limit_margin", self.plant.robot.limit_margin)
        # Build what the settings feed, so that a bad value is refused now, by name, not after minutes
        # of data collection.
        for seed in (self.train_seed, self.test_seed):
            self.collection(seed)
        self.training_options()
        integer(self.lip_points, "LearningConfig.lip_points", minimum=2)
        integer(self.lip_subset, "LearningConfig.lip_subset", minimum=2)
        integer(self.lip_iterations, "LearningConfig.lip_iterations", minimum=1)
        if not isinstance(self.friction, bool):
            raise TypeError(f"LearningConfig.friction must be True or False, got {self.friction!r}")

    def training_options(self, kernel: str = "gip") -> TrainingOptions:
        """The hyperparameter search of ``kernel``'s model: the per-joint search fields for SE and
        GIP, the ``lip_*`` fields for LIP (one search, no selection step)."""
        if kernel == "lip":
            return TrainingOptions(subset_size=min(self.lip_subset, self.lip_points), max_iterations=self.lip_iterations,
                                   seed=self.train_seed, selection_size=0)
        return TrainingOptions(subset_size=self.subset_size, max_iterations=self.max_iterations, seed=self.train_seed,
                               per_output=self.per_output, candidates=self.candidates, selection_size=self.selection_size,
                               select_noise=self.select_noise, noise_rule=self.noise_rule)

    def collection(self, seed: int) -> CollectionConfig:
        return CollectionConfig(duration=self.duration, seed=seed, amplitude=self.amplitude,
                                amplitude_measure=self.amplitude_measure, limit_margin=self.limit_margin,
                                torque_noise_std=self.torque_noise_std, plant=self.plant)

    def data_key(self, which: str) -> str:
        """Cache key of a data set: only what changes the collected samples."""
        seed = {"train": self.train_seed, "test": self.test_seed}[which]
        return digest({"collection": self.collection(seed).to_meta(), "which": which, "version": __version__, "excitation": EXCITATION})

    def settings(self, kernel: str | None) -> dict:
        """The configuration as plain values, less the fields that do not make ``kernel``'s model
        (the ``lip_*`` fields for SE, GIP and None, the per-joint search fields for LIP): what the
        cache keys and sweep task ids hash."""
        out = {**asdict(self), "plant": self.plant.to_dict()}
        return {k: v for k, v in out.items() if k not in self.fields_not_of(kernel)}

    def fields_not_of(self, kernel: str | None) -> tuple:
        """The fields that do not make ``kernel``'s model (see :meth:`settings`), and
        ``noise_rule`` at its default (so that the keys made before it existed stay valid)."""
        drop = SEARCH_FIELDS if kernel == "lip" else LIP_FIELDS
        if self.noise_rule == TrainingOptions.noise_rule:
            drop = (*drop, "noise_rule")
        return drop

    def model_key(self, kernel: str, fingerprint: str) -> str:
        """Cache key of a fitted model: the configuration that makes it (:meth:`settings`), the
        robot and the library version."""
        return digest({"config": self.settings(kernel), "kernel": kernel, "fingerprint": fingerprint,
                       "version": __version__, "excitation": EXCITATION, "training": SEARCH_REVISION})

    def training_set(self, kernel: str, train: InverseDynamicsDataset) -> InverseDynamicsDataset:
        """The points ``kernel``'s model is trained on: all of ``train`` for SE and GIP; for LIP
        ``lip_points`` of them drawn at random with the training seed (in time order)."""
        return train.sample(self.lip_points, self.train_seed) if kernel == "lip" else train


#: LearningConfig fields of the LIP model only, and of the per-joint (SE, GIP) search only.
LIP_FIELDS = ("lip_points", "lip_subset", "lip_iterations")
SEARCH_FIELDS = ("subset_size", "max_iterations", "per_output", "candidates", "selection_size", "select_noise", "noise_rule")


#: The learning settings on the command line (``examples/track.py``, ``examples/learn.py``): flag →
#: (LearningConfig field, type, help). Every default is ``LearningConfig()``'s.
OPTIONS = {
    "--train-seed": ("train_seed", int, "seed of the training reference"),
    "--test-seed": ("test_seed", int, "seed of the test reference"),
    "--data-duration": ("duration", float, "seconds of data per set (50 → 5,000 samples)"),
    "--train-amplitude": ("amplitude", float, "size of the excitation around q0 [rad], see --amplitude-measure"),
    "--amplitude-measure": ("amplitude_measure", str, "the amplitude is the excitation's peak excursion or its standard deviation"),
    "--limit-margin": ("limit_margin", float, "distance the excitation keeps from the joint limits [rad] (default: the robot's)"),
    "--noise": ("torque_noise_std", float, "torque measurement noise std [N·m]"),
    "--subset": ("subset_size", int, "points for the hyperparameter search"),
    "--iterations": ("max_iterations", int, "iterations of the hyperparameter search"),
    "--candidates": ("candidates", int, "hyperparameter searches per joint, each on its own subset"),
    "--selection-size": ("selection_size", int, "other training points on which each joint's search and noise are chosen"),
    "--noise-rule": ("noise_rule", str, "each joint's noise: by marginal likelihood on the selection set, or by predicting held-out runs of the data"),
    "--lip-points": ("lip_points", int, "training points of the LIP model's posterior"),
    "--lip-subset": ("lip_subset", int, "points for the LIP model's hyperparameter search"),
    "--lip-iterations": ("lip_iterations", int, "iterations of the LIP model's hyperparameter search"),
}


def add_learning_arguments(parser) -> None:
    """Add :data:`OPTIONS` and ``--no-friction`` to an ``argparse`` parser, defaults from
    ``LearningConfig``'s declared defaults (None: the robot's, resolved with the robot)."""
    defaults = {f.name: f.default for f in fields(LearningConfig)}
    group = parser.add_argument_group("training data and models (defaults: gpfl_drake.app.learning.LearningConfig)")
    for flag, (field, kind, text) in OPTIONS.items():
        default = defaults[field]
        group.add_argument(flag, dest=f"learning_{field}", type=kind, default=default, help=text + ("" if default is None else " (default %(default)s)"),
                           choices={"amplitude_measure": ("peak", "std"), "noise_rule": NOISE_RULES}.get(field))
    group.add_argument("--no-friction", dest="learning_friction", action="store_false", default=defaults["friction"],
                       help="GIP without the viscous-friction term")


def learning_from_args(args, plant: PlantOptions = PlantOptions()) -> LearningConfig:
    """The :class:`LearningConfig` of options parsed with :func:`add_learning_arguments`, on the robot
    and modelling options ``plant``; a bad value raises ValueError naming its flag."""
    given = {field: getattr(args, f"learning_{field}") for field in [f for f, _, _ in OPTIONS.values()] + ["friction"]}
    try:
        return LearningConfig(**given, plant=plant)
    except (TypeError, ValueError) as whole:
        for flag, (field, _, _) in OPTIONS.items():  # name the flag whose value alone is refused
            try:
                LearningConfig(**{field: given[field]}, plant=plant)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{flag} {given[field]!r}: {exc}") from None
        raise ValueError(f"these settings do not go together: {whole}") from None


def digest(obj, length: int = 12) -> str:
    """A cache key: the first ``length`` hex digits of the SHA-256 of ``obj`` as sorted JSON."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:length]


def _json(value):
    return json.loads(json.dumps(value, sort_keys=True, default=str))


def _mismatch(dataset: InverseDynamicsDataset, collection: CollectionConfig, plant) -> str | None:
    """Why a cached data set does not belong to ``collection`` on ``plant`` (None if it does)."""
    if tuple(dataset.joint_names) != joint_names(plant):
        return f"joints {tuple(dataset.joint_names)}, this robot's {joint_names(plant)}"
    theirs, ours = dataset.plant_fingerprint, plant_fingerprint(plant)
    if theirs != ours:
        return f"plant fingerprint {str(theirs)[:12]}…, this robot's {ours[:12]}…"
    if _json(dataset.meta.get("config")) != _json(collection.to_meta()):
        return "another collection configuration"
    return None


def load_or_collect(config: LearningConfig, which: str, cache_dir: Path | None, progress: bool | None = None) -> InverseDynamicsDataset:
    """The training (``which="train"``) or test data set, from ``cache_dir`` when present."""
    seed = {"train": config.train_seed, "test": config.test_seed}[which]
    path = Path(cache_dir) / f"data-{which}-{config.data_key(which)}.npz" if cache_dir else None
    plant = make_controller_plant(config.plant)
    if path is not None and path.is_file():
        try:
            cached = InverseDynamicsDataset.load(path)
            mismatch = _mismatch(cached, config.collection(seed), plant)
            if mismatch is None:
                return cached
            warnings.warn(f"cached data set {path} was not made for this robot and configuration ({mismatch}); "
                          "collecting anew", RuntimeWarning, stacklevel=2)
        except DataFileError as exc:
            log.info(f"cached data set unusable, collecting anew: {exc}")
    log.info(f"collecting the {which} set (seed {seed}, {config.duration:g} s at 1 kHz)")
    dataset = collect_dataset(config.collection(seed), progress=progress)
    if path is not None:
        dataset.save(path)
    return dataset


def _model_mismatch(model: GPInverseDynamics, config: LearningConfig, kernel: str, train: InverseDynamicsDataset) -> str | None:
    """Why a cached model was not trained as ``config`` asks (None if it was): its kernel, the
    friction term, the recorded training options or the recorded data's collection settings."""
    if model.kernel_name != kernel:
        return f"kernel {model.kernel_name!r}, asked {kernel!r}"
    gip = gip_terms(model.posterior.kernel)
    friction = gip[1] is not None if gip is not None else getattr(model.posterior.kernel, "friction", None)
    if friction is not None and friction != config.friction:
        return "with the friction term" if friction else "without the friction term"
    points, asked_points = model.info.get("num_points"), len(config.training_set(kernel, train))
    if points is not None and points != asked_points:
        return f"trained on {points} points, asked {asked_points}"
    asked = config.training_options(kernel).key()
    recorded = options_key(model.info.get("options") or {})
    if _json(recorded) != _json(asked):
        differ = sorted(k for k in set(asked) | set(recorded) if _json(asked.get(k)) != _json(recorded.get(k)))
        return f"training options {differ} differ"
    if _json((model.info.get("dataset_meta") or {}).get("config")) != _json(train.meta.get("config")):
        return "trained on data of another collection configuration"
    return None


def load_or_train(config: LearningConfig, kernel: str, train: InverseDynamicsDataset, cache_dir: Path | None,
                  progress: bool | None = None) -> GPInverseDynamics:
    """A fitted model for ``kernel``, from ``cache_dir`` when present: checked against the plant's
    fingerprint and against the training configuration the file records (another kernel, friction
    term, number of points, training options or data collection is trained anew, with a warning).
    LIP trains on :meth:`LearningConfig.training_set`'s ``lip_points`` of ``train``."""
    if kernel not in FILE_KERNELS:
        raise ValueError(f"unknown kernel {kernel!r}; choose from {FILE_KERNELS}")
    fingerprint = plant_fingerprint(make_controller_plant(config.plant))
    path = Path(cache_dir) / f"model-{kernel}-{config.model_key(kernel, fingerprint)}.npz" if cache_dir else None
    if path is not None and path.is_file():
        try:
            cached = GPInverseDynamics.load(path, expected_fingerprint=fingerprint)
            mismatch = _model_mismatch(cached, config, kernel, train)
            if mismatch is None:
                return cached
            warnings.warn(f"cached model {path} was not trained with this configuration ({mismatch}); training anew",
                          RuntimeWarning, stacklevel=2)
        except ModelFileError as exc:
            log.info(f"cached model unusable, training anew: {exc}")
    data, options = config.training_set(kernel, train), config.training_options(kernel)
    log.info(f"training the {kernel.upper()} model ({len(data)} points; hyperparameters on {min(options.subset_size, len(data))})")
    start = time.perf_counter()
    if progress is False:
        options = replace(options, verbose=False)
    model = train_inverse_dynamics(data, kernel, options=options, friction=config.friction)
    model.info["train_seconds"] = time.perf_counter() - start
    log.info(f"  {kernel.upper()} trained in {model.info['train_seconds']:.1f} s")
    if path is not None:
        model.save(path)
    return model


def evaluate_model(model: GPInverseDynamics, test: InverseDynamicsDataset) -> dict:
    """nMSE [%] per joint and absolute errors on ``test``."""
    prediction = model.predict(test.q, test.v, test.vdot)
    return {"nmse": nmse_percent(prediction, test.tau), "abs_error": np.abs(prediction - test.tau)}


def run_learning(config: LearningConfig, kernels=KERNELS, cache_dir: Path | None = None, progress: bool | None = None):
    """The whole experiment: training and test sets, one model per kernel (``"se"``, ``"gip"``,
    ``"lip"``), their evaluation.

    Returns ``(models, evaluations, train)``: ``{kernel: GPInverseDynamics}`` (LIP: a
    :class:`~gpfl_drake.lip_model.LIPInverseDynamics`), ``{kernel: evaluate_model(...)}`` and the
    training set.
    """
    unknown = [k for k in kernels if k not in FILE_KERNELS]
    if isinstance(kernels, str) or unknown:
        raise ValueError(f"kernels must be a sequence from {FILE_KERNELS}, got {kernels!r}")
    train = load_or_collect(config, "train", cache_dir, progress)
    test = load_or_collect(config, "test", cache_dir, progress)
    models = {k: load_or_train(config, k, train, cache_dir, progress) for k in kernels}
    return models, {k: evaluate_model(m, test) for k, m in models.items()}, train
