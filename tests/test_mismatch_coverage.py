"""Tests of gpfl_drake.mismatch.coverage: the reference-like data against Drake's inverse dynamics of
the true robot, the sensor noise as the controller saw it, the seeds it tracks, its settings refused by name."""

import dataclasses

import numpy as np
import pytest

from gpfl_drake.experiments import TrackingConfig
from gpfl_drake.metrics import nmse_percent
from gpfl_drake.mismatch.coverage import EXCITATION_SEEDS, ReferenceExcitation, collect_on_references, excitation_seeds, logged_samples
from gpfl_drake.mismatch.options import Payload, SensorNoise, TrueRobot, default_robot
from gpfl_drake.mismatch.world import oracle_model
from gpfl_drake.plant import joint_limits, make_controller_plant

SHORT = ReferenceExcitation(num_references=2, duration=1.0, downsample=5)
PAYLOAD_ONLY = TrueRobot(payload=Payload.solid_cylinder(4.0, 0.05, 0.15, com=(0.0, 0.0, 0.12)))


def test_samples_satisfy_the_true_robots_dynamics():
    # Noise-free robot: every logged (q, q̇, q̈, τ) must be a state and torque of the true plant
    # (Drake's exact inverse dynamics of the payload robot; central differences leave O(dt · jerk)).
    data = collect_on_references(PAYLOAD_ONLY, SHORT, progress=False)
    assert len(data) == 2 * len(range(0, 1001 - 2, 5))  # per reference: 1001 logged states, the two ends dropped, every 5th kept
    predicted = oracle_model(PAYLOAD_ONLY).inverse_dynamics(data.q, data.v, data.vdot)
    assert np.all(nmse_percent(predicted, data.tau) < 0.05)
    assert data.plant_fingerprint == oracle_model(PAYLOAD_ONLY).fingerprint != data.meta["nominal_fingerprint"]
    assert data.meta["reference_seeds"] == list(EXCITATION_SEEDS[:2]) and data.dt == pytest.approx(0.005)


def test_samples_reach_the_speeds_of_the_references_they_track():
    data = collect_on_references(PAYLOAD_ONLY, SHORT, progress=False)
    t = np.arange(0.0, 1.0, 1e-3)
    reference_speed = np.max([np.abs(TrackingConfig(seed=s).reference().evaluate(t)[1]).max(axis=0) for s in EXCITATION_SEEDS[:2]], axis=0)
    assert np.allclose(np.abs(data.v).max(axis=0), reference_speed, rtol=0.05, atol=0.02)  # nominal FL at ω = 100 tracks them


def test_logged_state_carries_the_noise_the_controller_saw():
    noisy = dataclasses.replace(PAYLOAD_ONLY, noise=SensorNoise(torque_std=0.5, position_std=1e-3, velocity_std=2e-3, seed=3))

    class Run:  # a tracking result of 11 steps with a known true state and torque
        t = np.arange(11) * 1e-3
        q, v, tau = np.ones((11, 7)), np.zeros((11, 7)), np.full((11, 7), 2.0)

    q, v, vdot, tau = logged_samples(Run, noisy, run_seed=5, dt=1e-3, downsample=1)
    rng = np.random.default_rng([3, 5, 0])  # SensorNoise's documented stream of run 5: [steps, 2n] standard normals
    table = rng.standard_normal((13, 14)) * np.r_[np.full(7, 1e-3), np.full(7, 2e-3)]
    assert np.allclose(q, 1.0 + table[1:10, :7], rtol=0, atol=1e-15) and np.allclose(v, table[1:10, 7:], rtol=0, atol=1e-15)
    assert np.allclose(vdot, (table[2:11, 7:] - table[0:9, 7:]) / 2e-3)
    residual = tau - 2.0
    assert residual.shape == (9, 7) and 0.2 < residual.std() < 0.8  # the torque sensor's noise, 0.5 N·m


def test_seeds_that_leave_the_joint_limits_are_skipped():
    lower, upper = joint_limits(make_controller_plant())
    seeds = excitation_seeds(ReferenceExcitation(num_references=30))
    for seed in seeds:
        TrackingConfig(seed=seed).reference().check_limits(lower, upper, 5.0)  # raises if not inside
    skipped = sorted(set(EXCITATION_SEEDS[: EXCITATION_SEEDS.index(seeds[-1]) + 1]) - set(seeds))
    for seed in skipped:
        with pytest.raises(ValueError):
            TrackingConfig(seed=seed).reference().check_limits(lower, upper, 5.0)
    assert set(seeds).isdisjoint(range(20))  # never a seed of the evaluation or of the sweeps


@pytest.mark.parametrize("kwargs, message", [
    ({"num_references": 0}, "ReferenceExcitation.num_references"),
    ({"duration": -1.0}, "ReferenceExcitation.duration"),
    ({"omega": 0.0}, "ReferenceExcitation.omega"),
    ({"downsample": 0}, "ReferenceExcitation.downsample"),
    ({"first": 99, "num_references": 2}, "there are 100 excitation seeds"),
])
def test_bad_settings_are_refused_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ReferenceExcitation(**kwargs)


def test_only_a_true_robot_is_collected_on():
    with pytest.raises(TypeError, match="TrueRobot"):
        collect_on_references(default_robot().payload, SHORT, progress=False)


def test_distance_to_task_is_the_nearest_neighbour_in_task_std_units(rng):
    from scipy.spatial import cKDTree

    from gpfl_drake.data import InverseDynamicsDataset
    from gpfl_drake.mismatch.coverage import distance_to_task, task_states

    states = task_states(seeds=(0, 3), horizon=1.5, step=0.05)
    assert states[0].shape == (10, 21)  # 1 < t ≤ 1.5 every 0.05 s; (r, ṙ, r̈)
    X = np.vstack(list(states.values())) + rng.normal(0.0, 0.1, (20, 21))
    data = InverseDynamicsDataset(X[:, :7], X[:, 7:14], X[:, 14:], rng.normal(size=(20, 7)), 0.01, tuple(f"j{i}" for i in range(7)))
    std = np.vstack(list(states.values())).std(axis=0)
    for seed, got in distance_to_task(data, states).items():
        d, _ = cKDTree(X / std).query(states[int(seed)] / std)
        assert got["median"] == pytest.approx(np.median(d), rel=1e-12) and got["max"] == pytest.approx(d.max(), rel=1e-12)
