"""Tests of gpfl_drake.mismatch.ablation: the learned residual beats the URDF under a payload it does
not know (a short run), the matched noise against the reference family, the variants' settings
refused by name, an ablation that resumes from its own output, and its tables and figures."""

import functools
import json

import numpy as np
import pytest

import gpfl_drake.mismatch.ablation as ablation
from gpfl_drake.experiments import TrackingConfig, run_tracking
from gpfl_drake.gp import TrainingOptions
from gpfl_drake.mismatch.ablation import CHOSEN, Cache, Variant, check_scenarios, controller_factory, matched_noise, run_ablation, worst
from gpfl_drake.mismatch.coverage import ReferenceExcitation, collect_on_references
from gpfl_drake.mismatch.options import Payload, TrueRobot, default_robot
from gpfl_drake.mismatch.report import ablation_table, write_ablation_report
from gpfl_drake.mismatch.study import steady_state
from gpfl_drake.mismatch.world import TrueWorld, nominal_model
from gpfl_drake.plant import PlantOptions
from helpers import NOMINAL_Q0
from gpfl_drake.residual import train_residual
from gpfl_drake.trajectories import filtered_noise_reference

pytestmark = pytest.mark.usefixtures("single_thread_math")


def test_the_chosen_residual_beats_nominal_fl_under_an_unknown_payload():
    # A 5 kg tool the URDF lacks; the chosen kind of model (GIP residual on reference-like data) from
    # 3 s of data, tracked at the compliant ω = 10 on the paper's reference seed 0 (not an excitation seed).
    robot = TrueRobot(payload=Payload.solid_cylinder(5.0, 0.05, 0.15, com=(0.0, 0.0, 0.12)))
    nominal = nominal_model()
    data = collect_on_references(robot, ReferenceExcitation(num_references=2, duration=1.5, downsample=5), progress=False)
    model = train_residual(data, nominal, CHOSEN.kernel, options=TrainingOptions(subset_size=100, max_iterations=15, seed=0, verbose=False))
    config = TrackingConfig(duration=1.5, seed=0, omega=10.0)
    errors = {}
    for name, m, law, fingerprint in (("nominal", nominal, "fl", nominal.fingerprint), ("learned", model, CHOSEN.law, data.plant_fingerprint)):
        errors[name] = steady_state(run_tracking(controller_factory(m, law, fingerprint, name)(config), config, world=TrueWorld(robot)))["error_deg"]
    assert errors["learned"] < 0.8 * errors["nominal"], errors  # the target is below; measured: about half


def test_matched_noise_has_the_reference_familys_spread():
    m = matched_noise()
    assert abs(m["cutoff_hz"] / m["cutoff_hz_from_accelerations"] - 1) < 0.05  # the two moments agree on one cut-off
    t = np.arange(0.0, 5.0, 1e-3)
    family = [TrackingConfig(seed=s).reference().evaluate(t) for s in range(2000, 2040)]  # other seeds of the family
    r = np.concatenate([f[0] - f[0][0] for f in family])
    rd = np.concatenate([f[1] for f in family])
    noise = filtered_noise_reference(NOMINAL_Q0, m["amplitude"], 100.0, 1e-3, 7, m["cutoff_hz"], measure="std")
    x = noise.r - NOMINAL_Q0
    assert x.std() == pytest.approx(r.std(), rel=0.1)
    assert noise.rd.std() / x.std() == pytest.approx(rd.std() / r.std(), rel=0.1)


@pytest.mark.parametrize("kwargs, message", [
    ({"protocol": "chirp"}, "Variant.protocol must be one of"),
    ({"kernel": "rbf"}, r"kernel must be one of \('se', 'gip', 'lip'\)"),
    ({"samples": 200, "points": 201}, "points must be None or an integer from 2 to samples"),
    ({"law": "ff_pd"}, "law 'fl' or 'fl_dce'"),
    ({"protocol": "reference", "samples": 1200}, "multiple of 500"),
    ({"samples": 0}, "positive multiple of 1"),
])
def test_bad_variants_are_refused_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Variant("v", "lever", **kwargs)


def test_ablation_resumes_from_its_output_and_reports(tmp_path, monkeypatch):
    tiny = (Variant("tiny", "test", protocol="paper", samples=200, kernel="se", residual=True, subset=40, iterations=3),)
    first = run_ablation(tmp_path, tmp_path / "cache", tiny, seeds=(0,), horizon=1.2, progress=False)
    assert set(first["rows"]) == {"tiny"} and set(first["baselines"]) == {"nominal FL", "oracle FL"}
    assert set(first["rows"]["tiny"]["runs"]["no_error"]) == {"10.0", "25.0"}
    assert len(list((tmp_path / "cache").glob("*.npz"))) == 2  # one data set, one model

    def no_tracking(*args, **kwargs):
        raise AssertionError("a resumed ablation must not track again")

    monkeypatch.setattr(ablation, "run_tracking", no_tracking)
    again = run_ablation(tmp_path, tmp_path / "cache", tiny, seeds=(0,), horizon=1.2, progress=False)
    assert again == json.loads((tmp_path / "ablation.json").read_text()) == first
    nominal = worst(first["baselines"]["nominal FL"])["no_error"]["10.0"]
    table = ablation_table(first)
    assert "| tiny | test | GP-FL-DCE (SE residual) | 200 |" in table and f"| nominal FL | baseline | – | – | {nominal:.3g} (1.00; 1.00)" in table
    assert set(first["coverage"]) == {"paper, 200"} and first["coverage"]["paper, 200"]["0"]["median"] > 0
    assert "| paper, 200 |" in write_ablation_report(first, tmp_path)
    assert (tmp_path / "mismatch_ablation.png").stat().st_size > 10_000


def test_other_training_defaults_give_another_model_key(monkeypatch):
    """A model cached before a change of the library's search defaults is not served after it."""
    variant = Variant("tiny", "test", protocol="paper", samples=200, kernel="se", residual=True, subset=40, iterations=3)
    before = variant.model_key()
    assert before["training"]["subset_size"] == 40 and before["training"]["max_iterations"] == 3 and "verbose" not in before["training"]
    monkeypatch.setattr(ablation, "TrainingOptions", functools.partial(TrainingOptions, noise_floor=1e-6))
    after = variant.model_key()
    assert after != before and after["training"]["noise_floor"] == 1e-6
    assert {k: v for k, v in after.items() if k != "training"} == {k: v for k, v in before.items() if k != "training"}
    monkeypatch.setattr(ablation, "SEARCH_REVISION", ablation.SEARCH_REVISION + 1)  # a change of the search the fields do not show
    assert variant.model_key()["training"]["revision"] == after["training"]["revision"] + 1


def test_a_lip_residual_trains_on_its_points_with_one_search_and_is_served_from_the_cache(tmp_path, monkeypatch):
    variant = Variant("tiny lip", "test", protocol="paper", samples=200, kernel="lip", residual=True, subset=16, iterations=2, points=50)
    assert variant.training_options().selection_size == 0 and variant.model_key()["points"] == 50
    assert "points" not in CHOSEN.model_key()  # the variants without it keep their keys
    cache = Cache(tmp_path)
    robot = TrueRobot(payload=Payload.solid_cylinder(2.0, 0.05, 0.15, com=(0.0, 0.0, 0.12)))
    model, fingerprint = cache.model(variant, robot)
    assert model.residual.kernel_name == "lip" and model.residual.info["num_points"] == 50
    data = cache.data(variant, robot)
    assert len(data) == 200 and fingerprint == data.plant_fingerprint
    monkeypatch.setattr(ablation, "train_inverse_dynamics", lambda *a, **k: pytest.fail("the cached LIP model was trained again"))
    again, _ = cache.model(variant, robot)
    np.testing.assert_array_equal(again.residual.posterior.alpha, model.residual.posterior.alpha)


def test_the_cache_keys_carry_the_robot_and_the_iiwa14_scenarios_are_refused_elsewhere(tmp_path):
    """The iiwa 14 scenario fits the iiwa 7 (its link names): the same variant and true robot on the
    two robots are two cache entries. On the Panda the scenarios are refused before any work."""
    robot = default_robot()
    iiwa14, iiwa7 = Cache(tmp_path), Cache(tmp_path, PlantOptions(robot="iiwa7"))
    check_scenarios(iiwa14.plant)
    check_scenarios(iiwa7.plant)
    assert iiwa14.data_path(CHOSEN, robot) != iiwa7.data_path(CHOSEN, robot)
    assert iiwa14.model_path(CHOSEN, robot) != iiwa7.model_path(CHOSEN, robot)
    assert iiwa14.data_path(CHOSEN, robot) == Cache(tmp_path, PlantOptions(robot="iiwa14")).data_path(CHOSEN, robot)
    with pytest.raises(ValueError, match="the default scenario \\(an iiwa 14 scenario\\) does not fit robot 'panda': TrueRobot.link_mass_scale"):
        run_ablation(tmp_path / "out", tmp_path / "cache", plant=PlantOptions(robot="panda"), progress=False)
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()
