"""The mismatch study end to end on tiny settings (examples/mismatch.py, the payload sweep), its
settings refused by name (a scenario that does not fit the robot among them, before any work), and
the bookkeeping it rests on (payload masses, the robot in the config's record)."""

import dataclasses
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from gpfl_drake.mismatch.options import Payload, TrueRobot, default_robot, payload_cylinder, payload_robot
from gpfl_drake.mismatch.report import write_payload_report
from gpfl_drake.mismatch.study import FF_PD, NOMINAL, ORACLE, MismatchConfig, collect, learn, payload_sweep, sweep_masses, with_payload_mass
from gpfl_drake.mismatch.world import nominal_model
from gpfl_drake.plant import PlantOptions
from gpfl_drake.robot import load_robot
from helpers import assert_png

PANDA = PlantOptions(robot="panda")

pytestmark = pytest.mark.usefixtures("single_thread_math")
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "mismatch.py"
TINY = dict(train_duration=1.0, test_duration=0.5, subset_size=30, max_iterations=2, horizon=1.1, kernels=("gip",))


def example():
    spec = importlib.util.spec_from_file_location("example_mismatch", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_example_runs_every_controller_and_writes_its_tables_and_figure(tmp_path, capsys):
    out = tmp_path / "mismatch"
    argv = ["--train-duration", "1", "--test-duration", "0.5", "--subset", "30", "--iterations", "2", "--horizon", "1.1",
            "--kernels", "gip", "--omegas", "10", "100", "--out", str(out), "--quiet"]
    assert example().main(argv) == 0
    printed = capsys.readouterr()
    assert "| nominal (URDF) |" in printed.out and "| GP-FL-DCE (GIP residual) |" in printed.out and printed.err == ""
    report = json.loads((out / "mismatch.json").read_text())
    labels = {NOMINAL, ORACLE, FF_PD, "GP-FL (GIP)", "GP-FL-DCE (GIP)", "GP-FL (GIP residual)", "GP-FL-DCE (GIP residual)"}
    for experiment in ("no_error", "initial_error"):
        assert set(report["steady_state"][experiment]) == labels
        assert set(report["steady_state"][experiment][NOMINAL]) == {"10.0", "100.0"}
        assert set(report["steady_state"][experiment][FF_PD]) == {"any"}
    assert set(report["nmse_percent"]) == {"nominal (URDF)", "oracle", "GIP", "GIP residual"}
    assert report["config"]["robot"] == json.loads(json.dumps(default_robot().to_dict()))
    assert PlantOptions.from_dict(report["config"]["plant"]) == PlantOptions()  # the robot is in the record
    assert_png(out / "steady_state_vs_omega.png")


def test_the_study_learns_lip_black_box_and_residual_with_one_search():
    config = MismatchConfig(**{**TINY, "kernels": ("lip",), "subset_size": 12})
    train, _ = collect(config, progress=False)
    models = learn(config, train, nominal_model(config.plant))
    assert set(models) == {("lip", "black-box"), ("lip", "residual")}
    black_box, residual = models["lip", "black-box"], models["lip", "residual"].residual
    for gp in (black_box, residual):
        assert gp.kernel_name == "lip" and gp.info["num_points"] == len(train)
        assert gp.info["options"]["selection_size"] == 0 and gp.info["options"]["subset_size"] == 12
    # the residual GP learned τ − τ_nom, not τ: its targets are the data's torques less the nominal model's
    nominal = nominal_model(config.plant)
    expected = train.tau - np.array([nominal.inverse_dynamics(q, v, a) for q, v, a in zip(train.q, train.v, train.vdot)])
    np.testing.assert_allclose(residual.posterior.Y.T, expected, rtol=1e-9, atol=1e-9)


def test_payload_sweep_learns_and_tracks_on_each_robot(tmp_path):
    sweep = payload_sweep(MismatchConfig(**TINY), masses=(0.0, 6.0), omegas=(100.0,), progress=False)
    assert sweep["masses"] == [0.0, 6.0] and set(sweep["steady_state"]) == {"0.0", "6.0"}
    nominal_at = {m: sweep["nmse_percent"][m]["nominal (URDF)"] for m in ("0.0", "6.0")}
    assert np.mean(nominal_at["6.0"]) > np.mean(nominal_at["0.0"])  # the heavier payload, the worse the URDF's model
    printed = write_payload_report(sweep, tmp_path)
    assert "| nominal FL |" in printed and assert_png(tmp_path / "steady_state_vs_payload.png") is None


@pytest.mark.parametrize("kwargs, error, message", [
    ({"omegas": (10.0, 30.0)}, ValueError, "must hold the paper's ω = 100"),
    ({"omegas": (-10.0, 100.0)}, ValueError, "MismatchConfig.omegas must be > 0"),
    ({"low_omega": 20.0}, ValueError, "low_omega 20.0 must be one of omegas"),
    ({"kernels": ("se", "rbf")}, ValueError, "MismatchConfig.kernels must be a sequence from"),
    ({"kernels": "se"}, ValueError, "MismatchConfig.kernels must be a sequence from"),
    ({"robot": {"payload": {}}}, TypeError, "MismatchConfig.robot must be a TrueRobot"),
    ({"train_duration": 0.0}, ValueError, "CollectionConfig.duration must be > 0"),
    ({"amplitude": -0.1}, ValueError, "CollectionConfig.amplitude must be > 0"),
    ({"subset_size": 1}, ValueError, "TrainingOptions.subset_size must be >= 2"),
    ({"horizon": float("nan")}, ValueError, "TrackingConfig.duration must be finite"),
    ({"zeta": 0.0}, ValueError, "TrackingConfig.zeta must be > 0"),
    ({"plant": "panda"}, TypeError, "MismatchConfig.plant must be a PlantOptions"),
    ({"plant": PANDA}, ValueError, "MismatchConfig.robot does not fit robot 'panda': TrueRobot.link_mass_scale names ['iiwa_link_1',"),
    ({"plant": PANDA, "robot": payload_robot(mass=9.5)}, ValueError, "Payload.mass 9.5 kg is more than 9 kg (3 times the rated 3 kg of robot 'panda'"),
    ({"robot": TrueRobot(payload=Payload(mass=1.0, link="panda_link8"))}, ValueError, "Payload.link 'panda_link8' is not a frame of robot 'iiwa14'"),
], ids=lambda x: str(x) if isinstance(x, dict) else "")
def test_study_settings_are_refused_by_name(kwargs, error, message):
    with pytest.raises(error) as err:
        MismatchConfig(**kwargs)
    assert message in str(err.value)


@pytest.mark.parametrize("argv, message", [
    (["--omegas", "10", "30"], "must hold the paper's ω = 100"),
    (["--payload", "-1"], "payload_mass"),
    (["--friction-scale", "-2"], "friction_scale must be >= 0"),
    (["--payload", "43"], "Payload.mass 43 kg is more than 42 kg (3 times the rated 14 kg of robot 'iiwa14'"),
    (["--robot", "panda"], "--scenario default (an iiwa 14 scenario) does not fit --robot panda: TrueRobot.link_mass_scale names ['iiwa_link_1',"),
    (["--robot", "panda", "--scenario", "payload", "--payload", "10"], "--scenario payload (a payload) does not fit --robot panda: Payload.mass 10 kg is more than 9 kg"),
    (["--robot", "panda", "--scenario", "payload", "--friction-scale", "2"], "--friction-scale applies to --scenario default only"),
    (["--robot", "panda", "--scenario", "payload", "--ablation"], "the default scenario (an iiwa 14 scenario) does not fit robot 'panda'"),
    (["--robot", "panda", "--scenario", "payload", "--payload-sweep", "--masses", "0", "9.5"], "--masses 9.5: Payload.mass 9.5 kg is more than 9 kg"),
    (["--robot", "nao"], "--robot nao: unknown robot 'nao'"),
])
def test_bad_options_are_usage_errors_before_any_work(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_:
        example().main(argv)
    assert exit_.value.code == 2 and message in capsys.readouterr().err


def test_payload_mass_keeps_the_shape_and_scales_the_inertia():
    robot = default_robot()
    heavier = with_payload_mass(robot, 10.0)
    assert heavier.payload.mass == 10.0 and heavier.payload.com == robot.payload.com and heavier.payload.link == robot.payload.link
    assert np.allclose(heavier.payload.inertia, 2.0 * np.array(robot.payload.inertia))
    assert with_payload_mass(robot, 0.0).payload == Payload()
    assert with_payload_mass(TrueRobot(), 5.0).payload == payload_cylinder(5.0)  # on the end-effector frame
    assert heavier.friction == robot.friction and heavier.noise == robot.noise


def test_the_sweep_masses_are_fractions_of_the_rated_payload_and_are_checked_before_any_work():
    assert sweep_masses() == (0.0, 3.5, 7.0, 10.5, 14.0)  # the iiwa 14's, as before
    assert sweep_masses(PANDA) == (0.0, 0.75, 1.5, 2.25, 3.0)
    unrated = PlantOptions(robot=dataclasses.replace(load_robot("panda"), rated_payload=None))
    with pytest.raises(ValueError, match="robot 'panda' states no rated payload: give the payload sweep its masses"):
        sweep_masses(unrated)
    with pytest.raises(ValueError, match="Payload.mass 50 kg is more than 42 kg"):
        payload_sweep(MismatchConfig(**TINY), masses=(0.0, 50.0), progress=False)


def test_a_study_of_the_panda_carries_its_robot():
    config = MismatchConfig(robot=payload_robot(load_robot("panda")), plant=PANDA, **TINY)
    record = json.loads(json.dumps(config.to_dict()))
    assert PlantOptions.from_dict(record["plant"]) == PANDA and record["plant"]["robot"]["name"] == "panda"
    assert TrueRobot.from_dict(record["robot"]) == config.robot and record["robot"]["payload"]["mass"] == 1.0
