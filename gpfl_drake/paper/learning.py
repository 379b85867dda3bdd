"""The learning experiment of Section V-A: collect → train SE and GIP → evaluate, with a file cache."""

from __future__ import annotations

import hashlib
import json
import sys
import time
import warnings
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from gpfl_drake.collection import CollectionConfig, collect_dataset
from gpfl_drake import __version__
from gpfl_drake.data import DataFileError, InverseDynamicsDataset
from gpfl_drake.gp import TrainingOptions
from gpfl_drake.gp_model import KERNELS, GPInverseDynamics, ModelFileError, train_inverse_dynamics
from gpfl_drake.metrics import nmse_percent
from gpfl_drake.plant import PlantOptions, joint_names, joint_types, make_controller_plant, plant_fingerprint


@dataclass(frozen=True)
class LearningConfig:
    """Settings of the learning experiment.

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
        ``amplitude_measure``.
    amplitude_measure : {"peak", "std"}
        ``amplitude`` is the largest excursion or the standard deviation
        (:class:`~gpfl_drake.collection.CollectionConfig`).
    limit_margin : float
        Distance the reference keeps from the joint limits [rad].
    subset_size : int
        Points for the marginal-likelihood search (the posterior uses all of them).
    max_iterations : int
        L-BFGS iterations of the search.
    friction : bool
        GIP with the linear viscous-friction term.
    plant : PlantOptions
    """

    train_seed: int = 1
    test_seed: int = 2
    duration: float = 50.0
    torque_noise_std: float = 0.0
    amplitude: float = 0.3
    amplitude_measure: str = "peak"
    limit_margin: float = 0.2
    subset_size: int = 500
    max_iterations: int = 200
    friction: bool = True
    plant: PlantOptions = PlantOptions()

    def __post_init__(self):
        # Build what the settings feed, so that a bad value is refused now, by name, not after minutes
        # of data collection.
        for seed in (self.train_seed, self.test_seed):
            self.collection(seed)
        self.training_options()
        if not isinstance(self.friction, bool):
            raise TypeError(f"LearningConfig.friction must be True or False, got {self.friction!r}")

    def training_options(self) -> TrainingOptions:
        return TrainingOptions(subset_size=self.subset_size, max_iterations=self.max_iterations, seed=self.train_seed)

    def collection(self, seed: int) -> CollectionConfig:
        return CollectionConfig(duration=self.duration, seed=seed, amplitude=self.amplitude,
                                amplitude_measure=self.amplitude_measure, limit_margin=self.limit_margin,
                                torque_noise_std=self.torque_noise_std, plant=self.plant)

    def data_key(self, which: str) -> str:
        """Cache key of a data set: only what changes the collected samples."""
        seed = {"train": self.train_seed, "test": self.test_seed}[which]
        return _digest({"collection": asdict(self.collection(seed)), "which": which, "version": __version__})

    def model_key(self, kernel: str, fingerprint: str) -> str:
        """Cache key of a fitted model: the whole configuration, the robot and the library version."""
        return _digest({"config": asdict(self), "kernel": kernel, "fingerprint": fingerprint, "version": __version__})


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:12]


def _sayer(progress: bool | None):
    """Status lines on stderr, unless ``progress`` is False (quiet)."""
    return (lambda msg: None) if progress is False else (lambda msg: print(msg, file=sys.stderr, flush=True))


def _json(value):
    return json.loads(json.dumps(value, sort_keys=True, default=str))


def _mismatch(dataset: InverseDynamicsDataset, collection: CollectionConfig, plant) -> str | None:
    """Why a cached data set does not belong to ``collection`` on ``plant`` (None if it does)."""
    if tuple(dataset.joint_names) != joint_names(plant):
        return f"joints {tuple(dataset.joint_names)}, this robot's {joint_names(plant)}"
    theirs, ours = dataset.meta.get("plant_fingerprint"), plant_fingerprint(plant)
    if theirs != ours:
        return f"plant fingerprint {str(theirs)[:12]}…, this robot's {ours[:12]}…"
    if _json(dataset.meta.get("config")) != _json(collection.to_meta()):
        return "another collection configuration"
    return None


def load_or_collect(config: LearningConfig, which: str, cache_dir: Path | None, progress: bool | None = None) -> InverseDynamicsDataset:
    """The training (``which="train"``) or test data set, from ``cache_dir`` when present."""
    _say = _sayer(progress)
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
            _say(f"cached data set unusable, collecting anew: {exc}")
    _say(f"collecting the {which} set (seed {seed}, {config.duration:g} s at 1 kHz)")
    dataset = collect_dataset(config.collection(seed), progress=progress)
    dataset.meta["joint_types"] = list(joint_types(plant))
    if path is not None:
        dataset.save(path)
    return dataset


def load_or_train(config: LearningConfig, kernel: str, train: InverseDynamicsDataset, cache_dir: Path | None,
                  progress: bool | None = None) -> GPInverseDynamics:
    """A fitted model for ``kernel``, from ``cache_dir`` when present (checked against the plant)."""
    _say = _sayer(progress)
    if kernel not in KERNELS:
        raise ValueError(f"unknown kernel {kernel!r}; choose from {KERNELS}")
    fingerprint = plant_fingerprint(make_controller_plant(config.plant))
    path = Path(cache_dir) / f"model-{kernel}-{config.model_key(kernel, fingerprint)}.npz" if cache_dir else None
    if path is not None and path.is_file():
        try:
            return GPInverseDynamics.load(path, expected_fingerprint=fingerprint)
        except ModelFileError as exc:
            _say(f"cached model unusable, training anew: {exc}")
    _say(f"training the {kernel.upper()} model ({len(train)} points; hyperparameters on {config.subset_size})")
    start = time.perf_counter()
    options = config.training_options() if progress is not False else replace(config.training_options(), verbose=False)
    model = train_inverse_dynamics(train, kernel, options=options, friction=config.friction)
    model.info["train_seconds"] = time.perf_counter() - start
    _say(f"  {kernel.upper()} trained in {model.info['train_seconds']:.1f} s")
    if path is not None:
        model.save(path)
    return model


def evaluate_model(model: GPInverseDynamics, test: InverseDynamicsDataset) -> dict:
    """nMSE [%] per joint and absolute errors on ``test``."""
    prediction = model.predict(test.q, test.v, test.vdot)
    return {"nmse": nmse_percent(prediction, test.tau), "abs_error": np.abs(prediction - test.tau)}


def run_learning(config: LearningConfig, kernels=KERNELS, cache_dir: Path | None = None, progress: bool | None = None):
    """The whole experiment: training and test sets, one model per kernel, their evaluation.

    Returns ``(models, evaluations, train)``: ``{kernel: GPInverseDynamics}``, ``{kernel:
    evaluate_model(...)}`` and the training set.
    """
    unknown = [k for k in kernels if k not in KERNELS]
    if isinstance(kernels, str) or unknown:
        raise ValueError(f"kernels must be a sequence from {KERNELS}, got {kernels!r}")
    train = load_or_collect(config, "train", cache_dir, progress)
    test = load_or_collect(config, "test", cache_dir, progress)
    models = {k: load_or_train(config, k, train, cache_dir, progress) for k in kernels}
    return models, {k: evaluate_model(m, test) for k, m in models.items()}, train
