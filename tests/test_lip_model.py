"""The LIP model: trained by marginal likelihood on Drake's inverse dynamics of the rail arm (a
prismatic and three revolute joints), it predicts held-out torques, its inertia matrix and gravity
are Drake's, its components decompose its mean exactly, its likelihood is the Gaussian's, and its
model files load back as they were written (or are refused by name)."""

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from gpfl_drake.gp import TrainingOptions
from gpfl_drake.data import InverseDynamicsDataset
from gpfl_drake.gp_model import GPInverseDynamics, ModelFileError, train_inverse_dynamics
from gpfl_drake.lip_model import LIPInverseDynamics, LIPPosterior, train_lip
from gpfl_drake.plant import ExactInverseDynamics, PlantOptions, joint_limits, make_controller_plant, plant_fingerprint
from gpfl_drake.robot import load_robot
from helpers import load_bad_file, npz_arrays, one_thread, rewrite_header


@pytest.fixture(scope="module")
def rail():
    options = PlantOptions(robot=load_robot("rail_arm"))
    plant = make_controller_plant(options)
    lower, upper = joint_limits(plant)
    return {"plant": plant, "exact": ExactInverseDynamics(plant), "lower": lower, "upper": upper,
            "types": options.robot.facts.joint_types, "names": tuple(options.robot.facts.joint_names)}


def draw(rail, count, seed):
    """Random states inside the limits and Drake's torques there."""
    rng = np.random.default_rng(seed)
    lo, hi = rail["lower"], rail["upper"]
    n = lo.size
    q = rng.uniform(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo), (count, n))
    v, a = rng.normal(0.0, 0.5, (count, n)), rng.normal(0.0, 2.0, (count, n))
    return q, v, a, rail["exact"].inverse_dynamics(q, v, a)


@pytest.fixture(scope="module")
def model(rail):
    """A LIP model of 50 random states, trained as any model is (train_inverse_dynamics)."""
    q, v, a, tau = draw(rail, 50, seed=0)
    data = InverseDynamicsDataset(q, v, a, tau, 1e-3, rail["names"], joint_types=rail["types"],
                                  plant_fingerprint=plant_fingerprint(rail["plant"]))
    with one_thread():
        return train_inverse_dynamics(data, "lip", options=TrainingOptions(subset_size=None, max_iterations=40, verbose=False,
                                                                            selection_size=0))


def test_lip_learns_the_rail_arms_inverse_dynamics_and_its_inertia_and_gravity(rail, model):
    assert isinstance(model, LIPInverseDynamics) and model.info["num_points"] == 50
    q, v, a, tau = draw(rail, 100, seed=1)
    with one_thread():
        nmse = 100 * ((model.predict(q, v, a) - tau) ** 2).mean(0) / tau.var(0)
        assert np.all(nmse < 10.0), nmse  # 50 training points, 40 iterations: 0.05-5 % (the slide the worst)
        errors, gravity = [], []
        for k in range(10):
            truth = rail["exact"].components(q[k], v[k])
            M = model.inertia_from_kinetic_energy(q[k])
            np.testing.assert_array_equal(M, M.T)  # symmetric by construction
            assert np.linalg.eigvalsh(M).min() > 0
            errors.append(np.linalg.norm(M - truth.M) / np.linalg.norm(truth.M))
            gravity.append(np.linalg.norm(model.components(q[k], v[k]).g - truth.g))
    assert np.median(errors) < 0.1, errors
    assert np.max(gravity) < 0.05 * np.abs(tau).max(), gravity  # the rail is horizontal: gravity acts on the arm alone


def test_components_decompose_the_mean_and_the_inertia_is_the_kinetic_energys(rail, model):
    q, v, a, _ = draw(rail, 3, seed=2)
    with one_thread():
        for k in range(3):
            c = model.components(q[k], v[k])
            tau = model.predict(q[k], v[k], a[k])
            np.testing.assert_allclose(c.M @ a[k] + c.n, tau, rtol=1e-8, atol=1e-8 * np.abs(tau).max())
            M = model.inertia_from_kinetic_energy(q[k])
            np.testing.assert_allclose(M, c.M, rtol=1e-6, atol=1e-6 * np.abs(M).max())
            T, _ = model.energies(q[k], v[k])
            assert T == pytest.approx(0.5 * v[k] @ M @ v[k], rel=1e-6)


def test_log_marginal_likelihood_is_the_gaussian_of_the_gram_matrix(rail):
    q, v, a, tau = draw(rail, 12, seed=3)
    from gpfl_drake.lip import LIPKernel

    kernel = LIPKernel(rail["types"])
    posterior = LIPPosterior(kernel, np.hstack([q, v, a]), tau.T, noise_var=np.full(4, 0.5))
    G = posterior.gram().numpy()
    want = multivariate_normal(mean=np.zeros(G.shape[0]), cov=G).logpdf(tau.T.reshape(-1))
    assert posterior.log_marginal_likelihood() == pytest.approx(want, rel=1e-10)
    np.testing.assert_allclose(posterior.alpha.reshape(-1), np.linalg.solve(G, tau.T.reshape(-1)), rtol=1e-8)


def test_a_factor_too_large_to_keep_is_made_again_and_duplicate_inputs_get_jitter(rail, monkeypatch):
    import gpfl_drake.lip_model as lip_model
    from gpfl_drake.lip import LIPKernel

    q, v, a, tau = draw(rail, 12, seed=4)
    X, Y = np.hstack([q, v, a]), tau.T
    kept = LIPPosterior(LIPKernel(rail["types"]), X, Y, noise_var=np.full(4, 0.5))
    monkeypatch.setattr(lip_model, "KEEP_FACTOR_BYTES", 0)
    lean = LIPPosterior(LIPKernel(rail["types"]), X, Y, noise_var=np.full(4, 0.5))
    assert lean._L is None and kept._L is not None
    np.testing.assert_array_equal(lean.alpha, kept.alpha)
    assert lean.log_marginal_likelihood() == kept.log_marginal_likelihood()  # its factor made again, the same
    # every input twice, with a noise far below round-off: singular without the jitter, which is recorded
    twice = LIPPosterior(LIPKernel(rail["types"]), np.vstack([X, X]), np.hstack([Y, Y]), noise_var=np.full(4, 1e-300))
    G = twice.gram().numpy()
    assert 0 < twice.jitter <= 1e-4 * np.diag(G).mean()
    G[np.diag_indices_from(G)] += twice.jitter
    np.testing.assert_allclose(G @ twice.alpha.reshape(-1), np.hstack([Y, Y]).reshape(-1), atol=1e-6 * np.abs(Y).max())


def test_a_lip_model_file_loads_as_it_was_written(model, rail, tmp_path):
    path = model.save(tmp_path / "lip.npz")
    loaded = GPInverseDynamics.load(path, expected_fingerprint=model.fingerprint, joint_names=rail["names"])
    assert isinstance(loaded, LIPInverseDynamics) and loaded.kernel_name == "lip"
    q, v, a, _ = draw(rail, 4, seed=4)
    np.testing.assert_array_equal(loaded.predict(q, v, a), model.predict(q, v, a))
    with pytest.raises(ModelFileError, match="fingerprint"):
        GPInverseDynamics.load(path, expected_fingerprint="another robot")


def _altered(name, change):
    def make(raw, path):
        src = path.with_name("src.npz")
        src.write_bytes(raw)
        arrays = npz_arrays(src)
        arrays[name] = change(arrays[name])
        with open(path, "wb") as f:
            np.savez(f, **arrays)
    return make


@pytest.mark.parametrize("make_bad,match", [
    (_altered("alpha", lambda a: a * (1 + 1e-6)), "does not reproduce its own training targets"),
    (_altered("param:potential", lambda a: a[:, :2]), "'potential' has shape"),
    (_altered("noise_var", lambda a: -a), "noise variances must be positive"),
    (lambda raw, path: rewrite_header(raw, path, kernel_spec={"type": "LIP", "joint_types": ["revolute"] * 4, "friction": True}),
     "LIP kernel_spec with the header's joint types"),
])
def test_a_bad_lip_model_file_is_refused_by_name(model, tmp_path, make_bad, match):
    good = model.save(tmp_path / "good.npz")
    _, message = load_bad_file(good, make_bad, tmp_path, GPInverseDynamics.load, ModelFileError)
    assert match in message, message


def test_bad_training_input_is_refused_by_name(rail):
    X = np.zeros((5, 12))
    with pytest.raises(ValueError, match="12 columns"):
        train_lip(np.zeros((5, 9)), np.zeros((4, 5)), rail["types"])
    with pytest.raises(ValueError, match=r"Y must be \[4, 5\]"):
        train_lip(X, np.zeros((5, 4)), rail["types"])
    with pytest.raises(ValueError, match="without the selection step"):
        train_lip(X, np.ones((4, 5)), rail["types"], TrainingOptions())  # the per-joint GPs' default selection_size


def test_without_options_lip_trains_with_its_own_default_search(rail):
    from gpfl_drake.lip_model import DEFAULT_OPTIONS

    q, v, a, tau = draw(rail, 10, seed=5)
    data = InverseDynamicsDataset(q, v, a, tau, 1e-3, rail["names"], joint_types=rail["types"])
    with one_thread():
        model = train_inverse_dynamics(data, "lip", options=None)
    assert model.info["options"] == dict(vars(DEFAULT_OPTIONS))
    assert (DEFAULT_OPTIONS.subset_size, DEFAULT_OPTIONS.max_iterations, DEFAULT_OPTIONS.selection_size) == (200, 100, 0)
