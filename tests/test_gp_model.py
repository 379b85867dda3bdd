"""Tests of gpfl_drake.gp_model: GP inverse-dynamics models on small Drake plants (the acrobot,
and the cart-pole with its prismatic joint), checked against Drake's exact dynamics; model files
(round trips and every kind of bad file); input validation."""

import json
import re

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JointIndex, MultibodyForces

from gpfl_drake import npzfile
from gpfl_drake.data import InverseDynamicsDataset
from gpfl_drake.gp import TrainingOptions
from gpfl_drake.gp_model import FORMAT_VERSION, MAX_JOINTS, GPInverseDynamics, ModelFileError, train_inverse_dynamics
from gpfl_drake.kernels import GIP, ViscousFriction, velocity_dims
from gpfl_drake.plant import joint_names, joint_types, plant_fingerprint
from helpers import BAD_FILES, N, load_bad_file, newer_version, npz_arrays, rewrite_header

pytestmark = pytest.mark.usefixtures("single_thread_math")

PLANTS = {
    "acrobot": "package://drake/examples/acrobot/Acrobot.urdf",
    "cart_pole": "package://drake/examples/multibody/cart_pole/cart_pole.sdf",
}
N_TRAIN, N_TEST = 250, 200
OPTIONS = TrainingOptions(subset_size=None, max_iterations=10, verbose=False)


def make_plant(url: str) -> MultibodyPlant:
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModels(url=url)
    plant.Finalize()
    return plant


class DrakeTruth:
    """Drake's exact dynamics of one plant, computed here independently of gpfl_drake.plant."""

    def __init__(self, plant):
        self.plant, self.ctx, self.forces = plant, plant.CreateDefaultContext(), MultibodyForces(plant)
        self.n = plant.num_velocities()
        self.damping = np.zeros(self.n)
        for i in range(plant.num_joints()):
            joint = plant.get_joint(JointIndex(i))
            if joint.num_velocities() == 1:
                self.damping[joint.velocity_start()] = joint.default_damping()

    def set(self, q, v):
        self.plant.SetPositions(self.ctx, q)
        self.plant.SetVelocities(self.ctx, v)

    def tau(self, q, v, vdot):
        """Generalized forces on every joint (actuated or not), with force elements (gravity, damping)."""
        self.set(q, v)
        self.plant.CalcForceElementsContribution(self.ctx, self.forces)
        return self.plant.CalcInverseDynamics(self.ctx, vdot, self.forces)

    def components(self, q, v):
        """Exact M(q), g = -tau_g(q) and n = C(q, v) v - tau_g + D v."""
        self.set(q, v)
        M = self.plant.CalcMassMatrix(self.ctx)
        tau_g = self.plant.CalcGravityGeneralizedForces(self.ctx)
        n = self.plant.CalcBiasTerm(self.ctx) - tau_g + self.damping * v
        return M, -tau_g, n


def sample_states(types, count, rng):
    kinds = np.array(types)
    q = np.where(kinds == "revolute", rng.uniform(-np.pi, np.pi, (count, len(types))), rng.uniform(-1.0, 1.0, (count, len(types))))
    return q, rng.normal(0.0, 1.5, (count, len(types))), rng.normal(0.0, 3.0, (count, len(types)))


def nmse(pred, tau):
    return 100.0 * np.mean((pred - tau) ** 2, axis=0) / np.var(tau, axis=0)


def build_case(name):
    """Noise-free (q, v, vdot) → tau data of one small plant; GIP and SE models trained on it."""
    plant = make_plant(PLANTS[name])
    truth = DrakeTruth(plant)
    types = joint_types(plant)
    rng = np.random.default_rng({"acrobot": 101, "cart_pole": 202}[name])
    q, v, a = sample_states(types, N_TRAIN + N_TEST, rng)
    tau = np.array([truth.tau(*row) for row in zip(q, v, a)])
    train = InverseDynamicsDataset(q[:N_TRAIN], v[:N_TRAIN], a[:N_TRAIN], tau[:N_TRAIN], 0.01, joint_names(plant),
                                   joint_types=types, plant_fingerprint=plant_fingerprint(plant))
    test = tuple(x[N_TRAIN:] for x in (q, v, a, tau))
    models = {k: train_inverse_dynamics(train, k, options=OPTIONS) for k in ("gip", "se")}
    scores = {k: nmse(m.predict(*test[:3]), test[3]) for k, m in models.items()}
    return dict(name=name, plant=plant, truth=truth, types=types, train=train, test=test, models=models, nmse=scores)


@pytest.fixture(scope="module")
def cases(single_thread_math):
    return {}


@pytest.fixture(scope="module", params=sorted(PLANTS))
def small_plant(request, cases):
    if request.param not in cases:
        cases[request.param] = build_case(request.param)
    return cases[request.param]


@pytest.fixture(scope="module")
def acrobot(cases):
    """The acrobot case alone (for the file tests, which need only one model)."""
    if "acrobot" not in cases:
        cases["acrobot"] = build_case("acrobot")
    return cases["acrobot"]


def test_plant_joint_types(small_plant):
    expected = {"acrobot": ("revolute", "revolute"), "cart_pole": ("prismatic", "revolute")}[small_plant["name"]]
    assert small_plant["types"] == expected
    model = small_plant["models"]["gip"]
    assert model.joint_types == expected
    assert model.joint_names == joint_names(small_plant["plant"])
    assert model.fingerprint == plant_fingerprint(small_plant["plant"])
    # only one joint is actuated, yet every joint carries a generalized force in the data
    assert small_plant["plant"].num_actuators() == 1
    assert np.all(np.std(small_plant["train"].tau, axis=0) > 0.5)


def test_gip_predicts_held_out_torques(small_plant):
    scores = small_plant["nmse"]["gip"]
    assert scores.shape == (2,)
    assert np.all(scores < 1e-6), scores  # percent (measured ~1e-13 %: the GIP kernel represents these dynamics exactly)


def test_se_is_weaker_than_gip(small_plant):
    """Measured: GIP nMSE ~1e-13 %, SE ~1e-4 .. 1e-1 % on the same data (orders of magnitude apart)."""
    gip, se = small_plant["nmse"]["gip"], small_plant["nmse"]["se"]
    assert np.all(se < 5.0), se  # SE still learns something
    assert np.max(se / gip) > 100.0, (se, gip)


def test_gip_components_match_drake(small_plant):
    """ĝ, M̂, n̂ (fast path and plain queries) equal Drake's M, g, n.

    Tolerance per joint i: 100 × the rms held-out torque error of that joint's GP (from its nMSE)
    plus 1e-8 of the torque std. The component queries (q, 0, 0), (q, 0, 1_j), (q, v, 0) lie in the
    training distribution; measured errors are 1-4 × the rms error.
    """
    model, truth = small_plant["models"]["gip"], small_plant["truth"]
    tau_test = small_plant["test"][3]
    rms = np.sqrt(small_plant["nmse"]["gip"] / 100.0 * np.var(tau_test, axis=0))
    tol = 100.0 * rms + 1e-8 * np.std(tau_test, axis=0)
    assert np.all(tol < 1e-3 * np.std(tau_test, axis=0))  # the check is tight in absolute terms too
    rng = np.random.default_rng(5)
    q, v, _ = sample_states(small_plant["types"], 15, rng)
    worst = 0.0
    for qi, vi in zip(q, v):
        M, g, n = truth.components(qi, vi)
        np.testing.assert_allclose(n, truth.tau(qi, vi, np.zeros(2)), atol=1e-12)  # the truth is self-consistent
        for comp in (model.components(qi, vi), model.components_plain(qi, vi)):
            for est, ref in ((comp.M, M), (comp.g, g), (comp.n, n)):
                err = np.abs(est - ref)
                err = err.max(axis=1) if err.ndim == 2 else err  # row i belongs to GP i
                worst = max(worst, float(np.max(err / tol)))
                assert np.all(err <= tol), (err, tol)
            np.testing.assert_allclose(comp.torque(np.ones(2)), truth.tau(qi, vi, np.ones(2)), atol=float(3 * tol.max()))
    assert worst < 1.0


# -- model files ------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["se", "gip"])
def test_save_load_reproduces_predictions_bit_for_bit(small_plant, kind, tmp_path):
    model = small_plant["models"][kind]
    path = model.save(tmp_path / "sub" / f"{kind}.npz")
    assert path.is_file() and not path.with_name(path.name + ".tmp").exists()
    loaded = GPInverseDynamics.load(path, expected_fingerprint=model.fingerprint, joint_names=model.joint_names)
    q, v, a, _ = small_plant["test"]
    assert np.array_equal(loaded.predict(q, v, a), model.predict(q, v, a))
    m1, s1 = model.predict(q, v, a, return_std=True)
    m2, s2 = loaded.predict(q, v, a, return_std=True)
    assert np.array_equal(m1, m2) and np.array_equal(s1, s2)
    assert np.all(s1 >= 0)
    for i in range(5):
        c1, c2 = model.components(q[i], v[i]), loaded.components(q[i], v[i])
        for f in ("M", "n", "g"):
            assert np.array_equal(getattr(c1, f), getattr(c2, f))
        assert np.array_equal(model.inverse_dynamics(q[i], v[i], a[i]), loaded.inverse_dynamics(q[i], v[i], a[i]))
    assert (loaded.kernel_name, loaded.joint_names, loaded.joint_types, loaded.fingerprint) == (
        model.kernel_name, model.joint_names, model.joint_types, model.fingerprint)
    assert loaded.info == json.loads(json.dumps(model.info))
    assert np.array_equal(loaded.posterior.noise_var, model.posterior.noise_var)


@pytest.fixture(scope="module")
def model_file(acrobot, tmp_path_factory):
    model = acrobot["models"]["se"]
    return model, model.save(tmp_path_factory.mktemp("model") / "model.npz")


@pytest.mark.parametrize("make_bad", BAD_FILES, ids=[f.__name__ for f in BAD_FILES])
def test_bad_model_files_raise_model_file_error(model_file, make_bad, tmp_path):
    bad, message = load_bad_file(model_file[1], make_bad, tmp_path, GPInverseDynamics.load, ModelFileError)
    assert str(bad) in message
    expected = {"newer_version": "newer", "other_format": "not a gpfl_drake", "truncated": "corrupt or truncated",
                "corrupted": "corrupt or truncated", "text_file": "corrupt or truncated", "empty_file": "corrupt or truncated"}[make_bad.__name__]
    assert expected in message
    if make_bad is newer_version:
        assert "999" in message and str(FORMAT_VERSION) in message


def test_model_for_another_robot_is_refused(model_file):
    model, path = model_file
    with pytest.raises(ModelFileError, match="another robot"):
        GPInverseDynamics.load(path, expected_fingerprint="abc")
    with pytest.raises(ModelFileError, match="do not match"):
        GPInverseDynamics.load(path, joint_names=("joint_a", "joint_b"))
    with pytest.raises(ModelFileError, match="do not match"):
        GPInverseDynamics.load(path, joint_names=tuple(reversed(model.joint_names)))
    # the right robot loads
    assert GPInverseDynamics.load(path, expected_fingerprint=model.fingerprint, joint_names=list(model.joint_names)).joint_names == model.joint_names


def test_inconsistent_or_non_finite_model_file(model_file, tmp_path):
    _, path = model_file
    arrays = npz_arrays(path)
    for key, value in (("alpha", arrays["alpha"][:, :-1]), ("X", np.where(np.eye(*arrays["X"].shape, dtype=bool), np.nan, arrays["X"])),
                       ("Y", None)):
        bad = dict(arrays)
        if value is None:
            del bad[key]
        else:
            bad[key] = value
        target = tmp_path / f"{key}.npz"
        np.savez(target, **bad)
        with pytest.raises(ModelFileError, match="inconsistent|non-finite|corrupt"):
            GPInverseDynamics.load(target)


def test_missing_files_raise_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        GPInverseDynamics.load(tmp_path / "nope.npz")


def test_model_file_with_non_finite_hyperparameters_is_refused(model_file, tmp_path):
    _, path = model_file
    arrays = npz_arrays(path)
    name = next(k for k in arrays if k.startswith("param:"))
    arrays[name] = np.full_like(arrays[name], np.nan)
    np.savez(tmp_path / "nan.npz", **arrays)
    with pytest.raises(ModelFileError):
        GPInverseDynamics.load(tmp_path / "nan.npz")


def test_dataset_file_is_not_a_model(acrobot, tmp_path):
    with pytest.raises(ModelFileError, match="not a gpfl_drake GP model"):
        GPInverseDynamics.load(acrobot["train"].save(tmp_path / "data.npz"))


# -- argument validation ----------------------------------------------------------------------------
def test_unknown_kernel_is_refused_by_name(acrobot):
    with pytest.raises(ValueError, match="bogus"):
        train_inverse_dynamics(acrobot["train"], "bogus", options=OPTIONS)
    with pytest.raises(ValueError, match="joint types"):
        train_inverse_dynamics(acrobot["train"], "gip", joint_types=("revolute",), options=OPTIONS)


def test_predict_validates_inputs_by_name(acrobot):
    model = acrobot["models"]["gip"]
    z2, z3 = np.zeros(2), np.zeros(3)
    assert model.predict(z2, z2, z2).shape == (2,)
    assert model.predict(np.zeros((4, 2)), np.zeros((4, 2)), np.zeros((4, 2))).shape == (4, 2)
    with pytest.raises(ValueError, match=r"^q "):
        model.predict(z3, z2, z2)
    with pytest.raises(ValueError, match=r"^v "):
        model.predict(z2, z3, z2)
    with pytest.raises(ValueError, match=r"^vdot "):
        model.predict(z2, z2, z3)
    with pytest.raises(ValueError, match=r"^v "):
        model.predict(np.zeros((4, 2)), np.zeros((3, 2)), np.zeros((4, 2)))
    nan = np.array([0.0, np.nan])
    with pytest.raises(ValueError, match=r"^vdot has non-finite"):
        model.predict(z2, z2, nan)
    with pytest.raises(ValueError, match=r"^q has non-finite"):
        model.predict(np.array([np.inf, 0.0]), z2, z2, return_std=True)
    with pytest.raises(ValueError, match=r"^v "):
        model.inverse_dynamics(z2, nan, z2)
    with pytest.raises(ValueError, match=r"^q "):
        model.components(z3, z2)
    with pytest.raises(ValueError, match=r"^v "):
        model.components(z2, nan)


def test_model_file_with_foreign_hyperparameters_or_mismatched_kernel_is_refused(model_file, tmp_path):
    _, path = model_file
    arrays = npz_arrays(path)
    extra = dict(arrays, **{"param:bogus": np.zeros(3)})
    bad = tmp_path / "extra.npz"
    np.savez(bad, **extra)
    with pytest.raises(ModelFileError, match="bogus"):
        GPInverseDynamics.load(bad)
    header = json.loads(str(arrays["header"]))
    header["kernel_name"] = "gip" if header["kernel_spec"]["type"] == "SquaredExponential" else "se"
    renamed = tmp_path / "renamed.npz"
    np.savez(renamed, **dict(arrays, header=np.array(json.dumps(header))))
    with pytest.raises(ModelFileError, match="does not match its structure"):
        GPInverseDynamics.load(renamed)


HEADER_PROBLEMS = {
    "no_version": ({"format_version": None}, "format_version"),
    "string_version": ({"format_version": "1"}, "format_version"),
    "fractional_version": ({"format_version": 0.9}, "format_version"),
    "zero_version": ({"format_version": 0}, "format_version"),
    "bool_version": ({"format_version": True}, "format_version"),
    "unknown_kernel": ({"kernel_name": "bogus"}, "unknown kernel name"),
    "joint_names_string": ({"joint_names": "ab"}, "joint_names"),
    "duplicate_joint_names": ({"joint_names": ["a", "a"]}, "joint_names"),
    "bogus_joint_types": ({"joint_types": ["revolute", "hinge"]}, "joint_types"),
    "short_joint_types": ({"joint_types": ["revolute"]}, "joint_types"),
    "too_many_joints": ({"joint_names": ["a", "b", "c"], "joint_types": ["revolute"] * 3}, "do not fit 3 joints"),
}


@pytest.mark.parametrize("case", sorted(HEADER_PROBLEMS))
def test_model_file_with_a_bad_header_is_refused(model_file, tmp_path, case):
    changes, message = HEADER_PROBLEMS[case]
    _, good = model_file
    bad = tmp_path / f"{case}.npz"
    rewrite_header(good.read_bytes(), bad, **changes)
    with pytest.raises(ModelFileError, match=message) as err:
        GPInverseDynamics.load(bad)
    assert str(bad) in str(err.value)


def test_model_file_whose_hyperparameters_are_out_of_range_is_refused(model_file, tmp_path):
    """Hyperparameters are stored as logs: finite raw values can still mean a zero lengthscale or an
    infinite variance, which would give NaN torques in the control loop."""
    _, path = model_file
    arrays = npz_arrays(path)
    for name, shift in (("param:lengthscale", -800.0), ("param:variance", 800.0)):
        bad = tmp_path / f"{name[6:]}.npz"
        np.savez(bad, **dict(arrays, **{name: arrays[name] + shift}))
        with pytest.raises(ModelFileError, match="non-finite predictions"):
            GPInverseDynamics.load(bad)
    header = json.loads(str(arrays["header"]))
    header["kernel_spec"]["dims"] = list(range(100, 100 + len(header["kernel_spec"]["dims"])))
    bad = tmp_path / "dims.npz"
    np.savez(bad, **dict(arrays, header=np.array(json.dumps(header))))
    with pytest.raises(ModelFileError, match=str(bad)):
        GPInverseDynamics.load(bad)


def test_model_file_with_complex_arrays_is_refused(model_file, tmp_path):
    _, path = model_file
    arrays = npz_arrays(path)
    bad = tmp_path / "complex.npz"
    np.savez(bad, **dict(arrays, X=arrays["X"] + 0j))
    with pytest.raises(ModelFileError, match=r"\['X'\] are not real"):
        GPInverseDynamics.load(bad)


def test_model_calls_refuse_complex_input_and_name_the_right_argument(tiny_model):
    q = np.zeros(N)
    with pytest.raises(TypeError, match="q is complex"):
        tiny_model.inverse_dynamics(q + 0j, q, q)
    with pytest.raises(TypeError, match="vdot is complex"):
        tiny_model.predict(q, q, q + 0j)
    with pytest.raises(ValueError, match=rf"q must have shape \({N},\)"):
        tiny_model.components_plain(q[:-1], q)


@pytest.mark.parametrize("doctor, match", [
    (lambda a: {**a, "alpha": a["alpha"] * 1e6}, "does not reproduce its own training targets"),
    (lambda a: {**a, "alpha": np.where(np.arange(a["alpha"].size).reshape(a["alpha"].shape) == 3, 1e300, a["alpha"])},
     "does not reproduce its own training targets"),
    (lambda a: {**a, "Y": a["Y"] + 1.0}, "does not reproduce its own training targets"),
    (lambda a: {**a, "X": a["X"].astype(np.float16)}, r"\['X'\] are not real float64"),
    (lambda a: {**a, "alpha": a["alpha"].astype(np.float32)}, r"\['alpha'\] are not real float64"),
], ids=["alpha_x1e6", "one_alpha_1e300", "targets_moved", "X_float16", "alpha_float32"])
def test_a_doctored_model_file_is_refused(model_file, tmp_path, doctor, match):
    """A file whose posterior no longer solves (K + σ²I) α = y at its own training points (checked
    on load, at a sample of them) predicts nonsense; it is refused, as are non-float64 arrays."""
    model, path = model_file
    arrays = npz_arrays(path)
    header = json.loads(str(arrays.pop("header")))
    bad = tmp_path / "doctored.npz"
    npzfile.write(bad, header, doctor(arrays))
    with pytest.raises(ModelFileError, match=match):
        GPInverseDynamics.load(bad)
    assert GPInverseDynamics.load(path).num_joints == model.num_joints  # the original still loads


def test_default_training_searches_each_joint_on_its_own(acrobot):
    """``train_inverse_dynamics(data, "gip")`` with no options uses the library's default search:
    one L-BFGS search per joint (TrainingOptions.per_output, docs/fidelity.md), each run to its
    own end, and the model it gives still reproduces Drake's dynamics on held-out data."""
    train, (q, v, a, tau) = acrobot["train"], acrobot["test"]
    model = train_inverse_dynamics(train, "gip")
    assert model.info["options"] == {k: v for k, v in vars(TrainingOptions()).items()}
    assert model.info["options"]["per_output"] is True
    searches = model.info["iterations_per_search"]
    assert len(searches) == train.num_joints and all(1 <= it <= TrainingOptions().max_iterations for it in searches)
    assert np.all(nmse(model.predict(q, v, a), tau) < 1e-6)


def test_a_file_from_before_the_selection_step_loads(model_file, tmp_path):
    """Model files whose training record predates ``TrainingOptions.candidates``/``selection_size``/
    ``select_noise`` (and the selection's entries in ``info``) load and predict the same."""
    model, path = model_file
    arrays = npz_arrays(path)
    header = json.loads(str(arrays.pop("header")))
    new = ("candidates", "selection_size", "chosen_candidate", "selection_lml_per_point", "search_noise_var")
    assert all(k in header["info"] for k in new) and "select_noise" in header["info"]["options"]
    for k in new:
        header["info"].pop(k)
    for k in ("candidates", "selection_size", "select_noise"):
        header["info"]["options"].pop(k)
    old = tmp_path / "before_selection.npz"
    npzfile.write(old, header, arrays)
    loaded = GPInverseDynamics.load(old)
    n, X = model.num_joints, model.posterior.X[:5]
    q, v, a = X[:, :n], X[:, n : 2 * n], X[:, 2 * n :]
    np.testing.assert_array_equal(loaded.predict(q, v, a), model.predict(q, v, a))
    assert "candidates" not in loaded.info["options"]


def _peak_memory_growth(call) -> int:
    """Bytes by which the process's peak resident memory grew while ``call()`` ran (Linux: VmHWM,
    reset to the current size first); skips where the peak cannot be reset."""
    def status(field):
        with open("/proc/self/status") as f:
            return next(int(line.split()[1]) * 1024 for line in f if line.startswith(field))

    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")  # the peak resident size becomes the current one
    except OSError:
        pytest.skip("the peak resident memory cannot be reset here (Linux's /proc/self/clear_refs)")
    before = status("VmRSS:")
    call()
    return status("VmHWM:") - before


def _crafted_model_file(path, kernel_name, spec, arrays, n=7):
    header = {"format": "gpfl_drake.gp_model", "format_version": FORMAT_VERSION, "kernel_name": kernel_name, "kernel_spec": spec,
              "joint_names": [f"j{i}" for i in range(n)], "joint_types": ["revolute"] * n, "fingerprint": "",
              "input_order": ["q", "v", "vdot"], "info": {}}
    np.savez_compressed(path, header=np.array(json.dumps(header)), **arrays)
    return path


CRAFTED = {
    # two million outputs declared by zero-size arrays: a kernel of that many outputs is 0.8 GB
    "huge_J_no_points": ("gip", lambda: (GIP(("revolute",) * 7, 1) + ViscousFriction(velocity_dims(7), 1)).spec(),
                         {"X": np.zeros((0, 21)), "Y": np.zeros((2_000_000, 0)), "alpha": np.zeros((2_000_000, 0)),
                          "noise_var": np.ones(7)}, r"Y has shape \(2000000, 0\), expected \(7, 0\) for 7 joints"),
    # pairwise products of 2000 (repeated) inputs, from a 6 kB header list: 2 million weights per output
    "huge_spec": ("se", lambda: {"type": "QuadraticProducts", "dims": [0] * 2000},
                  {"X": np.zeros((4, 21)), "Y": np.zeros((7, 4)), "alpha": np.zeros((7, 4)), "noise_var": np.ones(7)},
                  "dims must be distinct input columns 0..20"),
}


@pytest.mark.parametrize("case", sorted(CRAFTED))
def test_a_small_file_declaring_huge_sizes_is_refused_before_allocating(tmp_path, case):
    """Every size a model file declares is checked against the others and the cap before anything
    is built from it: a few-kilobyte file cannot make the loader allocate hundreds of megabytes."""
    kernel_name, spec, arrays, message = CRAFTED[case]
    path = _crafted_model_file(tmp_path / f"{case}.npz", kernel_name, spec(), arrays)
    assert path.stat().st_size < 100_000
    errors = []

    def load():
        with pytest.raises(ModelFileError) as err:
            GPInverseDynamics.load(path)
        errors.append(str(err.value))

    growth = _peak_memory_growth(load)
    assert growth < 48 * 2**20, f"loading grew the peak memory by {growth / 2**20:.0f} MiB before refusing the file ({errors})"
    assert re.search(message, errors[0]) and str(path) in errors[0], errors


def test_a_model_file_declaring_too_many_joints_is_refused(tmp_path):
    n = MAX_JOINTS + 1
    path = _crafted_model_file(tmp_path / "joints.npz", "se", {"type": "SquaredExponential", "dims": list(range(3 * n))},
                               {"X": np.zeros((1, 3 * n)), "Y": np.zeros((n, 1)), "alpha": np.zeros((n, 1)), "noise_var": np.ones(n)}, n=n)
    with pytest.raises(ModelFileError, match=f"declares {n} joints; a gpfl_drake model has 1 to {MAX_JOINTS}"):
        GPInverseDynamics.load(path)


# -- fuzzing ----------------------------------------------------------------------------------------
# Files made from valid model files (SE; GIP with friction; GIP of format 1, friction inside) by
# structural edits (header fields and the kernel spec to other types, values, huge numbers, NaN,
# deep nesting; arrays to other shapes and dtypes, 0-size, object, float16, big-endian, strings;
# members that declare huge sizes or hold no array) and by damaged bytes either load as a model that
# predicts finite torques at its own training inputs or raise ModelFileError naming the file: within a
# deadline and a memory bound, and never unpickling anything. More examples: $GPFL_DRAKE_FUZZ_EXAMPLES.
import os  # noqa: E402
from unittest import mock  # noqa: E402

from hypothesis import example, given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from gpfl_drake import gp_model  # noqa: E402
from gpfl_drake.gp import GPPosterior  # noqa: E402
from gpfl_drake.gp_model import FILE_KERNELS, KERNELS, make_kernel  # noqa: E402
from gpfl_drake.lip import LIPKernel  # noqa: E402
from gpfl_drake.lip_model import LIPInverseDynamics, LIPPosterior  # noqa: E402
from helpers import MemoryProbe, Outcomes, apply_bytes, build_npz, byte_operations, fuzz_settings, npz_operations  # noqa: E402

#: The cap on a fuzzed file's declared arrays [bytes] ($GPFL_DRAKE_MAX_FILE_BYTES for the fuzz test;
#: it also caps the kernel the header may describe), small so that the memory bound below is tight.
FUZZ_CAP = 4 * 2**20
#: Entries of the load-time check's kernel blocks in the fuzz test (the loader's own: 2**20). Its GIP
#: evaluation holds a dozen temporaries of a block (about 100 MiB at 2**20 entries, whatever the
#: file's size): with smaller blocks the bound below follows the file, not that constant.
FUZZ_BLOCK_ENTRIES = 2**16
#: Peak memory one load may add: the arrays as read and the kernel's hyperparameters (each at most
#: the cap), and 16 MiB for the load-time check's blocks (a dozen of 0.5 MiB), the header's JSON
#: objects and the interpreter's, numpy's and torch's own buffers (4.4 MiB measured for a valid
#: GIP file of 3.8 MiB).
FUZZ_MEMORY = 2 * FUZZ_CAP + 16 * 2**20
FUZZ_FINGERPRINT = "fedcba9876543210" * 4


def _fuzz_models(folder):
    """Valid model files of 2 joints (revolute, prismatic) and 16 training points, with the posterior
    solved directly (no training): ``{name: (header, arrays)}`` for an SE model, a GIP model with
    friction, that GIP model as format 1 wrote it (friction inside GIP), and a LIP model."""
    rng = np.random.default_rng(11)
    types, names = ("revolute", "prismatic"), ("shoulder", "slide")
    X = rng.uniform(-1.0, 1.0, (16, 6))
    Y = np.stack([np.sin(X[:, 0]) + X[:, 4], X[:, 1] * X[:, 5] + 0.1 * X[:, 3]])
    bases = {}
    for kind in KERNELS:
        posterior = GPPosterior(make_kernel(kind, types, X, Y), X, Y, np.full(2, 1e-2))
        model = GPInverseDynamics(posterior, kind, names, types, FUZZ_FINGERPRINT, {"num_points": 16, "note": [1, 2.5, None]})
        arrays = npz_arrays(model.save(folder / f"{kind}.npz"))
        bases[kind] = (json.loads(str(arrays.pop("header"))), arrays)
    header, arrays = bases["gip"]
    gip, friction = header["kernel_spec"]["children"]
    legacy = {k: v for k, v in arrays.items() if not k.startswith("param:")}
    for name, value in arrays.items():
        if name.startswith("param:0."):
            legacy["param:" + name[len("param:0."):]] = value
        elif name.startswith("param:1."):
            legacy[f"param:{2 + len(types)}." + name[len("param:1."):]] = value
    bases["gip, format 1"] = (dict(header, format_version=1, kernel_spec=dict(gip, friction=True)), legacy)
    lip = LIPInverseDynamics(LIPPosterior(LIPKernel(types), X, Y, np.full(2, 1e-2)), names, types, FUZZ_FINGERPRINT, {"num_points": 16})
    arrays = npz_arrays(lip.save(folder / "lip.npz"))
    bases["lip"] = (json.loads(str(arrays.pop("header"))), arrays)
    return bases


def _check_model(model: GPInverseDynamics) -> None:
    """What a loaded model promises: one name and type per joint, a known kernel, a str fingerprint,
    a dict of info, and finite torques and standard deviations at its own training inputs."""
    n = model.num_joints
    assert n >= 1 and len(model.joint_names) == len(model.joint_types) == n
    assert set(model.joint_types) <= {"revolute", "prismatic"} and model.kernel_name in FILE_KERNELS
    assert isinstance(model.fingerprint, str) and isinstance(model.info, dict)
    X = model.training_inputs[:8]
    mean, std = model.predict(X[:, :n], X[:, n : 2 * n], X[:, 2 * n :], return_std=True)
    assert mean.shape == std.shape == (len(X), n) and np.all(np.isfinite(mean)) and np.all(np.isfinite(std)) and np.all(std >= 0)


def test_fuzzed_model_files_load_a_working_model_or_raise_model_file_error(tmp_path):
    bases = _fuzz_models(tmp_path)
    marker, path, probe = tmp_path / "unpickled", tmp_path / "fuzzed.npz", MemoryProbe()
    outcomes = Outcomes("model files")
    # damaged bytes mostly end at the zip layer (its CRCs and directory): a third of the examples have them
    cases = st.sampled_from(sorted(bases)).flatmap(lambda kind: st.tuples(
        st.just(kind), npz_operations(*bases[kind]), st.booleans(), byte_operations(keep=14), st.booleans()))

    @fuzz_settings(100)
    @given(case=cases)
    @example(case=("se", [("header", (("fingerprint",), "set", 5))], False, ("keep",), True))  # compared as a str
    def run(case):
        kind, ops, compress, damage, for_robot = case
        path.write_bytes(apply_bytes(build_npz(*bases[kind], ops, marker, compress), damage))
        robot = {"expected_fingerprint": FUZZ_FINGERPRINT, "joint_names": ("shoulder", "slide")} if for_robot else {}
        outcome = []

        def load():
            try:
                outcome.append(GPInverseDynamics.load(path, **robot))
            except ModelFileError as exc:  # the loader's own error; anything else fails the test
                outcome.append(exc)

        growth = probe.growth(load)
        assert not marker.exists(), "loading the file unpickled an object array"
        assert growth < FUZZ_MEMORY, f"loading grew the peak memory by {growth / 2**20:.0f} MiB"
        outcomes.add(outcome[0], path)
        if isinstance(outcome[0], ModelFileError):
            assert str(path) in str(outcome[0])
        else:
            _check_model(outcome[0])

    with mock.patch.dict(os.environ, {npzfile.ENV_MAX_BYTES: str(FUZZ_CAP)}), \
            mock.patch.object(gp_model, "_CHECK_BLOCK_ENTRIES", FUZZ_BLOCK_ENTRIES):
        for kind in bases:  # the valid files load (and everything the loader imports is loaded)
            path.write_bytes(build_npz(*bases[kind], [], marker))
            _check_model(GPInverseDynamics.load(path, expected_fingerprint=FUZZ_FINGERPRINT))
        run()
    outcomes.report()
