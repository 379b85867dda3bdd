"""Which lever makes a learned controller beat the wrong URDF, measured one at a time.

A :class:`Variant` is one way to get a learned model: the data protocol (:data:`PROTOCOLS`), the
number of training samples, the kernel, black-box or residual form, the control law and the
hyperparameter search. :func:`run_ablation` scores each on the default scenario
(:func:`~gpfl_drake.mismatch.options.default_robot`) against nominal FL and the oracle, over the
paper's reference seeds 0-3 in experiment 1 at ω = 10 and 25; :func:`run_targets` runs the chosen
variant and nominal FL in both experiments on both scenarios (:data:`~gpfl_drake.mismatch.options.SCENARIOS`).
The held-out scenario is used by :func:`run_targets` only. Both scenarios are the iiwa 14's: on
another robot (``plant``) they are refused by name before any work (:func:`check_scenarios`).

The data sets and the GPs are cached on disk (npz, :mod:`gpfl_drake.npzfile`), keyed by a hash of
everything they depend on; each row's tracking results are kept in its JSON output, so an
interrupted run resumes.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from gpfl_drake.app.controllers import EXPERIMENTS
from gpfl_drake.app.learning import digest
from gpfl_drake.app.threads import limited_threads
from gpfl_drake.collection import CollectionConfig, collect_dataset
from gpfl_drake.data import InverseDynamicsDataset
from gpfl_drake.experiments import TrackingConfig, run_tracking
from gpfl_drake.gp import SEARCH_REVISION, TrainingOptions
from gpfl_drake.gp_model import FILE_KERNELS, GPInverseDynamics, train_inverse_dynamics
from gpfl_drake.mismatch.coverage import EXCITATION_SEEDS, ReferenceExcitation, collect_on_references, distance_to_task, task_states
from gpfl_drake.mismatch.options import SCENARIOS, TrueRobot
from gpfl_drake.mismatch.study import NOMINAL, ORACLE, steady_state
from gpfl_drake.mismatch.world import TrueWorld, check_fits, nominal_model, oracle_model
from gpfl_drake.plant import PlantOptions, joint_limits
from gpfl_drake.progress import bar
from gpfl_drake.residual import ResidualInverseDynamics, residual_dataset
from gpfl_drake.systems import ModelBasedController, PlausibilityBounds
from gpfl_drake.trajectories import filtered_noise_reference

#: The data protocols: ``"paper"``: PD on 1 Hz filtered noise, ±0.3 rad (the paper's job);
#: ``"matched"``: PD on filtered noise whose std and cut-off match the task's (:func:`matched_noise`);
#: ``"reference"``: the reference-like excitation (:mod:`gpfl_drake.mismatch.coverage`).
PROTOCOLS = ("paper", "matched", "reference")
#: Samples per second of every protocol (1 kHz down-sampled by 10).
RATE = 100
OMEGAS, SEEDS = (10.0, 25.0), (0, 1, 2, 3)
TRAIN_SEED = 1


def matched_noise(horizon: float = 5.0, plant: PlantOptions = PlantOptions()) -> dict:
    """``{"amplitude", "cutoff_hz"}`` of the filtered noise whose spread matches the paper's reference
    family over ``horizon``: the amplitude is the family's standard deviation of ``r − q0`` (all
    joints, the first 100 excitation seeds' references); the cut-off scales the 1 Hz noise's ratio
    ``std(ṙ)/std(r)`` (linear in the cut-off) to the family's (the ratio of accelerations, quadratic
    in it, gives the same to 2 %; both are returned)."""
    t = np.arange(0.0, horizon, 1e-3)
    family = [TrackingConfig(duration=horizon, seed=s, plant=plant).reference().evaluate(t) for s in EXCITATION_SEEDS]
    r = np.concatenate([f[0] - f[0][0] for f in family])
    rd, rdd = (np.concatenate([f[k] for f in family]) for k in (1, 2))
    q0 = np.array(plant.robot.q0)
    unit = filtered_noise_reference(q0, 1.0, 200.0, 1e-3, 0, 1.0, measure="std")
    x = unit.r - q0
    by_velocity = (rd.std() / r.std()) / (unit.rd.std() / x.std())
    by_acceleration = np.sqrt((rdd.std() / r.std()) / (unit.rdd.std() / x.std()))
    return {"amplitude": float(r.std()), "cutoff_hz": float(by_velocity), "cutoff_hz_from_accelerations": float(by_acceleration)}


@dataclass(frozen=True)
class Variant:
    """One learned model and its controller.

    Attributes
    ----------
    name, lever : str
        The row's label and which lever it moves (for the table).
    protocol : str
        One of :data:`PROTOCOLS`.
    samples : int
        Training samples (``samples / 100`` s of PD data; or ``samples / 500`` references of 5 s).
    kernel : {"se", "gip", "lip"}
        ``"lip"``: one LIP GP over all joints (:mod:`gpfl_drake.lip_model`: one search on
        ``subset`` points, no selection step).
    residual : bool
        GP on ``τ − τ_nom`` over the URDF's model (:mod:`gpfl_drake.residual`), else on ``τ``.
    law : {"fl", "fl_dce"}
    subset, iterations : int
        Points and L-BFGS iterations of the hyperparameter search.
    points : int or None
        The posterior's points: that many of the ``samples`` drawn at random with the training seed
        (LIP's Gram matrix is ``n · points`` square); None: all of them.
    """

    name: str
    lever: str
    protocol: str = "paper"
    samples: int = 1500
    kernel: str = "gip"
    residual: bool = True
    law: str = "fl_dce"
    subset: int = 250
    iterations: int = 50
    points: int | None = None

    def __post_init__(self):
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"Variant.protocol must be one of {PROTOCOLS}, got {self.protocol!r}")
        if self.kernel not in FILE_KERNELS or self.law not in ("fl", "fl_dce"):
            raise ValueError(f"Variant {self.name!r}: kernel must be one of {FILE_KERNELS}, law 'fl' or 'fl_dce'")
        if self.points is not None and not (isinstance(self.points, int) and 2 <= self.points <= self.samples):
            raise ValueError(f"Variant {self.name!r}: points must be None or an integer from 2 to samples ({self.samples}), got {self.points!r}")
        per = 5 * RATE if self.protocol == "reference" else 1
        if self.samples < per or self.samples % per:
            raise ValueError(f"Variant {self.name!r}: samples must be a positive multiple of {per} for protocol {self.protocol!r}")

    @property
    def label(self) -> str:
        law = {"fl": "GP-FL", "fl_dce": "GP-FL-DCE"}[self.law]
        return f"{law} ({self.kernel.upper()}{' residual' if self.residual else ''})"

    def data_key(self) -> dict:
        return {"protocol": self.protocol, "samples": self.samples}

    def to_dict(self) -> dict:
        """The fields as the records hold them (``points`` only when set, so that the records of
        variants without it keep their settings)."""
        return {k: v for k, v in asdict(self).items() if not (k == "points" and v is None)}

    def training_options(self) -> TrainingOptions:
        """The hyperparameter search: the variant's subset and iterations, the library's other defaults
        (for LIP: one search, no selection step)."""
        lip = {"selection_size": 0} if self.kernel == "lip" else {}
        return TrainingOptions(subset_size=self.subset, max_iterations=self.iterations, seed=TRAIN_SEED, verbose=False, **lip)

    def model_key(self) -> dict:
        """What the variant's model depends on, the whole search included: a change of the library's
        training defaults gives another key (a model trained before is not reused)."""
        points = {} if self.points is None else {"points": self.points}
        return {**self.data_key(), "kernel": self.kernel, "residual": self.residual, "training": training_key(self.training_options()), **points}

    def training_set(self, data: InverseDynamicsDataset) -> InverseDynamicsDataset:
        """The points the variant's GP is trained on (:attr:`points` of ``data``, in time order)."""
        return data if self.points is None else data.sample(self.points, TRAIN_SEED)


def training_key(options: TrainingOptions) -> dict:
    """``options`` as cache keys and the records' settings hold them (``verbose`` changes nothing),
    with the search's revision (:data:`~gpfl_drake.gp.SEARCH_REVISION`)."""
    return {**options.key(), "revision": SEARCH_REVISION}


#: The ablation's rows: the study's starting point, then one lever at a time (see docs/mismatch.md).
ABLATION = (
    Variant("paper data, SE black-box", "start (study defaults)", kernel="se", residual=False),
    Variant("paper data, GIP black-box", "start (study defaults)", residual=False),
    Variant("paper data, SE residual", "residual form", kernel="se"),
    Variant("paper data, GIP residual", "residual form"),
    Variant("paper data ×3.3 (50 s), GIP residual", "more points", samples=5000),
    Variant("matched noise, GIP residual", "data cover the task", protocol="matched", samples=5000),
    Variant("reference-like, 1500, GIP residual", "data cover the task", protocol="reference", samples=1500),
    Variant("reference-like, GIP residual", "data cover the task", protocol="reference", samples=5000),
    Variant("reference-like, SE residual", "kernel", protocol="reference", samples=5000, kernel="se"),
    Variant("reference-like, SE black-box", "residual form", protocol="reference", samples=5000, kernel="se", residual=False),
    Variant("reference-like, GIP black-box", "residual form", protocol="reference", samples=5000, residual=False),
    Variant("reference-like, GIP residual, 200 iterations", "hyperparameters", protocol="reference", samples=5000, iterations=200),
)

#: The variant :func:`run_targets` runs (chosen on the default scenario's ablation, docs/mismatch.md).
CHOSEN = ABLATION[7]
#: The chosen variant's data with a LIP residual: its posterior on 1,000 of the 5,000 samples (LIP's
#: Gram matrix is 7 × 1,000 square), the search of the LIP study (200 points, 100 iterations).
LIP_RESIDUAL = Variant("reference-like, LIP residual, 1,000 points", "kernel", protocol="reference", samples=5000, kernel="lip",
                       subset=200, iterations=100, points=1000)
#: The variants ``examples/mismatch.py --targets`` can run, by the name of ``--target-variant``.
TARGET_VARIANTS = {"chosen": CHOSEN, "lip": LIP_RESIDUAL}


def _digest(*parts) -> str:
    return digest(list(parts), 16)


class Cache:
    """Data sets and GP models of :class:`Variant` s in ``folder`` (npz files, no pickle)."""

    def __init__(self, folder, plant: PlantOptions = PlantOptions(), progress=None):
        self.folder, self.plant, self.progress = Path(folder), plant, progress
        self.nominal = nominal_model(plant)

    def data_path(self, variant: Variant, robot: TrueRobot) -> Path:
        """The file of ``variant``'s data set on ``robot``, keyed by what it depends on (the plant options, robot included)."""
        return self.folder / f"data-{_digest(variant.data_key(), robot.to_dict(), self.plant.to_dict(), TRAIN_SEED)}.npz"

    def model_path(self, variant: Variant, robot: TrueRobot) -> Path:
        """The file of ``variant``'s GP on ``robot``, keyed as :meth:`data_path` and by the whole search."""
        return self.folder / f"model-{_digest(variant.model_key(), robot.to_dict(), self.plant.to_dict(), TRAIN_SEED)}.npz"

    def data(self, variant: Variant, robot: TrueRobot) -> InverseDynamicsDataset:
        path = self.data_path(variant, robot)
        if path.is_file():
            return InverseDynamicsDataset.load(path)
        if variant.protocol == "reference":
            data = collect_on_references(robot, ReferenceExcitation(num_references=variant.samples // (5 * RATE)), self.plant, self.progress)
        else:
            shape = {"amplitude": 0.3, "amplitude_measure": "peak", "cutoff_hz": 1.0, "limit_margin": 0.2}
            if variant.protocol == "matched":
                m = matched_noise(plant=self.plant)
                shape = {"amplitude": m["amplitude"], "amplitude_measure": "std", "cutoff_hz": m["cutoff_hz"], "limit_margin": 0.2}
            config = CollectionConfig(duration=variant.samples / RATE, seed=TRAIN_SEED, plant=self.plant, **shape)
            data = collect_dataset(config, progress=self.progress, world=TrueWorld(robot))
        self.folder.mkdir(parents=True, exist_ok=True)
        data.save(path)
        return data

    def model(self, variant: Variant, robot: TrueRobot):
        data = self.data(variant, robot)
        path = self.model_path(variant, robot)
        fingerprint = data.plant_fingerprint
        if path.is_file():
            gp = GPInverseDynamics.load(path, expected_fingerprint=fingerprint)
        else:
            options = variant.training_options()
            data = variant.training_set(data)
            target = residual_dataset(data, self.nominal) if variant.residual else data
            gp = train_inverse_dynamics(target, variant.kernel, options=options)
            self.folder.mkdir(parents=True, exist_ok=True)
            gp.save(path)
        return (ResidualInverseDynamics(self.nominal, gp) if variant.residual else gp), fingerprint


def evaluate(make, robot: TrueRobot, omegas=OMEGAS, experiments=("no_error",), seeds=SEEDS, horizon: float = 5.0,
             plant: PlantOptions = PlantOptions(), shown=None) -> dict:
    """``{experiment: {ω: {seed: steady_state}}}`` of the controller ``make(tracking_config)`` makes."""
    out = {}
    lower, upper = joint_limits(nominal_model(plant).plant)
    for experiment in experiments:
        for omega in omegas:
            for seed in seeds:
                config = TrackingConfig(duration=horizon, initial_error=EXPERIMENTS[experiment], seed=seed, omega=omega, plant=plant)
                reference = config.reference()
                reference.check_limits(lower, upper, horizon)
                try:
                    entry = steady_state(run_tracking(make(config), config, reference=reference, world=TrueWorld(robot)))
                except RuntimeError as exc:  # a non-finite torque stops the run
                    entry = {"error_deg": float("nan"), "joint": 0, "early_deg": None, "failed": True, "failure_time": None, "stopped": str(exc)}
                out.setdefault(experiment, {}).setdefault(str(omega), {})[str(seed)] = entry
                if shown is not None:
                    shown.update(1)
    return out


def controller_factory(model, law: str, fingerprint: str, label: str):
    return lambda config: ModelBasedController(model, law, *config.gains(), joint_names=model.joint_names,
                                               plant_fingerprint=fingerprint, name=label,
                                               bounds=PlausibilityBounds.from_robot(config.plant))


def worst(runs: dict) -> dict:
    """``{experiment: {ω: worst over seeds}}`` of :func:`evaluate`'s output (nan when a run stopped)."""
    return {e: {w: float(max(s["error_deg"] for s in by_seed.values())) for w, by_seed in by_omega.items()} for e, by_omega in runs.items()}


def _baselines(cache: Cache, robot: TrueRobot, experiments, seeds, horizon, shown) -> dict:
    nominal, oracle = cache.nominal, oracle_model(robot, cache.plant)
    return {NOMINAL: evaluate(controller_factory(nominal, "fl", nominal.fingerprint, NOMINAL), robot, OMEGAS, experiments, seeds,
                              horizon, cache.plant, shown),
            ORACLE: evaluate(controller_factory(oracle, "fl", oracle.fingerprint, ORACLE), robot, OMEGAS, experiments, seeds,
                             horizon, cache.plant, shown)}


def _load(path: Path, settings: dict) -> dict:
    settings = json.loads(json.dumps(settings))  # as the file holds it (tuples as lists)
    if path.is_file():
        previous = json.loads(path.read_text())
        if previous.get("settings") == settings:
            return previous
    return {"settings": settings, "rows": {}}


def _save(path: Path, record: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(record, indent=1))
    tmp.replace(path)


def check_scenarios(plant: PlantOptions = PlantOptions()) -> None:
    """Every scenario of :data:`~gpfl_drake.mismatch.options.SCENARIOS` fits the robot of ``plant``,
    or a ValueError naming the scenario and what does not fit (they are the iiwa 14's)."""
    for name, make in SCENARIOS.items():
        try:
            check_fits(make(), plant)
        except ValueError as exc:
            raise ValueError(f"the {name} scenario (an iiwa 14 scenario) does not fit robot {plant.robot.name!r}: {exc}") from None


def run_ablation(out, cache_folder, variants=ABLATION, seeds=SEEDS, horizon: float = 5.0, plant: PlantOptions = PlantOptions(),
                 progress=None) -> dict:
    """Every variant of ``variants`` on the default scenario, experiment 1, ω = 10 and 25, ``seeds``,
    on the robot of ``plant`` (:func:`check_scenarios`); written (and resumed from)
    ``out/ablation.json``. Returns that record."""
    check_scenarios(plant)
    robot = SCENARIOS["default"]()
    settings = {"scenario": "default", "robot": robot.to_dict(), "plant": plant.to_dict(), "omegas": list(OMEGAS), "seeds": list(seeds),
                "horizon": horizon, "experiments": ["no_error"], "matched_noise": matched_noise(horizon, plant),
                "training": training_key(TrainingOptions(verbose=False))}
    path = Path(out) / "ablation.json"
    record = _load(path, settings)
    cache = Cache(cache_folder, plant, progress=progress)
    todo = [v for v in variants if v.name not in record["rows"]]
    runs_each = len(OMEGAS) * len(seeds)
    with limited_threads(1), bar((2 if "baselines" not in record else 0) * runs_each + len(todo) * runs_each, "ablation runs", progress,
                           unit="run") as shown:
        if "baselines" not in record:
            record["baselines"] = _baselines(cache, robot, ("no_error",), seeds, horizon, shown)
            _save(path, record)
        for variant in todo:
            shown.set_postfix_str(variant.name)
            start = time.perf_counter()
            model, fingerprint = cache.model(variant, robot)
            learned = time.perf_counter() - start
            runs = evaluate(controller_factory(model, variant.law, fingerprint, variant.label), robot, OMEGAS, ("no_error",), seeds,
                            horizon, cache.plant, shown)
            record["rows"][variant.name] = {"variant": variant.to_dict(), "label": variant.label, "runs": runs,
                                            "learning_seconds": learned, "num_train": variant.samples}
            _save(path, record)
    states = task_states(seeds, horizon, plant=cache.plant)
    for variant in variants:  # how far the task's states are from each data set (cached: seconds)
        key = f"{variant.protocol}, {variant.samples}"
        if key not in record.setdefault("coverage", {}):
            record["coverage"][key] = distance_to_task(cache.data(variant, robot), states)
    _save(path, record)
    return record


def run_targets(out, cache_folder, variant: Variant = CHOSEN, seeds=SEEDS, horizon: float = 5.0, plant: PlantOptions = PlantOptions(),
                progress=None, name: str = "targets") -> dict:
    """The chosen variant (or another, such as :data:`LIP_RESIDUAL`) and nominal FL (and the oracle),
    learned anew on each scenario's robot, in both experiments at ω = 10 and 25 on ``seeds``, on the
    robot of ``plant`` (:func:`check_scenarios`); written (and resumed from) ``out/<name>.json``."""
    check_scenarios(plant)
    if not name or "/" in name or name.startswith("."):
        raise ValueError(f"run_targets: name must be a plain file stem, got {name!r}")
    settings = {"variant": variant.to_dict(), "training": training_key(variant.training_options()),
                "scenarios": {k: f().to_dict() for k, f in SCENARIOS.items()}, "plant": plant.to_dict(), "omegas": list(OMEGAS),
                "seeds": list(seeds), "horizon": horizon, "experiments": list(EXPERIMENTS)}
    path = Path(out) / f"{name}.json"
    record = _load(path, settings)
    cache = Cache(cache_folder, plant, progress=progress)
    todo = [name for name in SCENARIOS if name not in record["rows"]]
    runs_each = len(OMEGAS) * len(seeds) * len(EXPERIMENTS)
    with limited_threads(1), bar(3 * runs_each * len(todo), "target runs", progress, unit="run") as shown:
        for name in todo:
            robot = SCENARIOS[name]()
            shown.set_postfix_str(name)
            entry = _baselines(cache, robot, tuple(EXPERIMENTS), seeds, horizon, shown)
            model, fingerprint = cache.model(variant, robot)
            entry[variant.label] = evaluate(controller_factory(model, variant.law, fingerprint, variant.label), robot, OMEGAS,
                                            tuple(EXPERIMENTS), seeds, horizon, cache.plant, shown)
            record["rows"][name] = entry
            _save(path, record)
    return record
