"""Tests of gpfl_drake.collection: the PD data-collection run on the simulated iiwa (sample count,
limits, consistency with Drake's dynamics, torque noise) and its settings."""

import json

import numpy as np
import pytest

from gpfl_drake.collection import CollectionConfig, collect_dataset
from gpfl_drake.plant import PlantOptions, joint_limits, joint_names, plant_fingerprint
from gpfl_drake.trajectories import filtered_noise_reference
from helpers import NARROW, N

RAW_DT = 1e-3


@pytest.fixture(scope="module")
def collected():
    config = CollectionConfig(duration=2.0, seed=3, **NARROW)
    return config, collect_dataset(config, progress=False)


def test_collect_dataset_size_and_metadata(collected, controller_plant):
    config, ds = collected
    raw_samples = int(round(config.duration / RAW_DT)) + 1  # logged at t = 0, 1 ms, ..., 2 s
    interior = raw_samples - 2  # central differences drop both ends
    expected = len(range(0, interior, config.downsample))
    assert expected == (interior - 1) // config.downsample + 1 == 200
    assert len(ds) == expected
    assert ds.num_joints == N and ds.q.shape == ds.v.shape == ds.vdot.shape == ds.tau.shape == (expected, N)
    assert ds.dt == pytest.approx(RAW_DT * config.downsample)
    assert ds.joint_names == joint_names(controller_plant)
    assert ds.plant_fingerprint == plant_fingerprint(controller_plant)
    assert ds.meta["config"]["seed"] == 3 and ds.meta["config"]["duration"] == 2.0
    assert np.all(np.isfinite(ds.X)) and ds.X.shape == (expected, 3 * N)


@pytest.mark.parametrize("amplitude", [0.3, 1.0], ids=["narrow", "clamped"])
def test_collect_dataset_tracks_a_reference_inside_the_limits(collected, controller_plant, amplitude):
    """The reference rebuilt here is the one the run used (the logged torque is exactly the PD law on
    it); it stays inside the joint limits minus the margin, also when the requested amplitude (1 rad)
    exceeds the room of joint 4 (centre -1.2, limit ±2.094, margin 0.2 → 0.694 rad)."""
    config, ds = collected
    if amplitude != config.amplitude:
        config = CollectionConfig(duration=1.0, seed=5, amplitude=amplitude, limit_margin=NARROW["limit_margin"])
        ds = collect_dataset(config, progress=False)
    lower, upper = joint_limits(controller_plant)
    room = np.minimum(config.center - lower, upper - config.center) - config.limit_margin
    amp = np.minimum(config.amplitude, room)
    ref = filtered_noise_reference(config.center, amp, config.duration, RAW_DT, config.seed, config.cutoff_hz)
    # dataset sample k is raw sample 1 + k * downsample
    raw_index = 1 + config.downsample * np.arange(len(ds))
    # the logged torque is the PD law at that very sample: tau_k = Kp (r - q_k) + Kd (rd - v_k)
    pd = config.kp * (ref.r[raw_index] - ds.q) + config.kd * (ref.rd[raw_index] - ds.v)
    np.testing.assert_allclose(ds.tau, pd, rtol=0, atol=1e-9 * np.abs(ds.tau).max())
    # a sample off by one step would not satisfy it (measured: 3.5 N·m off)
    shifted = config.kp * (ref.r[raw_index + 1] - ds.q) + config.kd * (ref.rd[raw_index + 1] - ds.v)
    assert np.abs(shifted - ds.tau).max() > 1e-2
    assert np.all(ref.r >= lower + config.limit_margin) and np.all(ref.r <= upper - config.limit_margin)
    np.testing.assert_allclose(np.max(np.abs(ref.r - config.center), axis=0), amp, rtol=1e-14)
    if amplitude > 0.694:
        assert amp[3] == pytest.approx(0.6943951, abs=1e-6) and amp[3] < amplitude
    err = np.abs(ds.q - ref.r[raw_index])
    assert err.max() <= ds.meta["max_abs_tracking_error"] + 1e-12  # the recorded error covers the samples
    # The arm itself (not only the reference) stays clear of the joint limits, so no sample carries
    # joint-limit forces: measured clearance 0.56 rad (narrow) and 0.14 rad (clamped amplitude,
    # where the PD without gravity compensation lags by up to 0.47 rad).
    assert np.all(ds.q - lower >= 0.05) and np.all(upper - ds.q >= 0.05), (np.min(ds.q - lower), np.min(upper - ds.q))
    assert np.all(np.ptp(ds.q, axis=0) > 0.2)  # every joint is excited


def test_collect_dataset_std_amplitude_stays_inside_the_margin(controller_plant):
    """``amplitude_measure="std"``: joints with room keep the requested spread; the reference of
    every joint comes at most ``limit_margin`` close to each limit, the room measured on each side
    of the centre (the issue's wide protocol: std 0.3 rad, 0.25 rad from the limits). Joint 4
    (centre −1.2, limits ±2.094) has 0.644 rad below and 3.04 rad above: its excursion above
    passes 0.644 rad unshrunk."""
    config = CollectionConfig(duration=4.0, seed=2, amplitude=0.3, amplitude_measure="std", limit_margin=0.25)
    ds = collect_dataset(config, progress=False)
    lower, upper = joint_limits(controller_plant)
    room = np.vstack([config.center - lower, upper - config.center]) - config.limit_margin
    ref = filtered_noise_reference(config.center, 0.3, config.duration, RAW_DT, config.seed, config.cutoff_hz, measure="std", room=room)
    assert ref.r[:, 3].max() - config.center[3] > 0.644 and ref.r[:, 3].std() == pytest.approx(0.3, rel=1e-12)
    np.testing.assert_array_equal(config.excitation(lower, upper).r, ref.r)
    raw_index = 1 + config.downsample * np.arange(len(ds))
    pd = config.kp * (ref.r[raw_index] - ds.q) + config.kd * (ref.rd[raw_index] - ds.v)
    np.testing.assert_allclose(ds.tau, pd, rtol=0, atol=1e-9 * np.abs(ds.tau).max())
    assert np.all(ref.r >= lower + config.limit_margin - 1e-12) and np.all(ref.r <= upper - config.limit_margin + 1e-12)
    assert ds.meta["config"]["amplitude_measure"] == "std"
    with pytest.raises(ValueError, match="amplitude_measure"):
        CollectionConfig(amplitude_measure="max")


def test_collect_dataset_consistent_with_drake_dynamics(collected, exact_model):
    """tau_k vs. Drake's exact inverse dynamics at (q_k, v_k, central-difference vdot_k).

    The plant is discrete: v_{k+1} - v_k = dt · M⁻¹(tau_k - ...) with tau_k held over the step, so the
    central difference averages the steps k-1 and k and sees (tau_{k-1} + tau_k) / 2, i.e.
    ID(cd) - tau_k ≈ -(dt_raw / 2) · dtau/dt. Measured (seed 3, 2 s): raw residual rms 0.4-0.6 % of the
    torque std per joint (max 0.94 N·m on joint 2); after the half-step correction, with dtau/dt from
    the down-sampled data, the residual rms falls 3.6-13× (max 0.12 N·m, ≤ 0.4 % of the std).
    """
    _, ds = collected
    tau_id = exact_model.inverse_dynamics(ds.q, ds.v, ds.vdot)
    resid = tau_id - ds.tau
    std = np.std(ds.tau, axis=0)
    assert np.all(np.sqrt(np.mean(resid**2, axis=0)) < 0.015 * std), np.sqrt(np.mean(resid**2, axis=0)) / std
    tau_rate = np.gradient(ds.tau, ds.dt, axis=0)
    corrected = resid + 0.5 * RAW_DT * tau_rate
    inner = slice(5, -5)  # np.gradient is one-sided at the ends
    assert np.all(np.abs(corrected[inner]).max(axis=0) < 0.01 * std), np.abs(corrected[inner]).max(axis=0) / std
    rms_raw = np.sqrt(np.mean(resid[inner] ** 2, axis=0))
    rms_cor = np.sqrt(np.mean(corrected[inner] ** 2, axis=0))
    assert np.all(rms_cor < 0.4 * rms_raw), rms_cor / rms_raw  # measured 0.08-0.28


def test_torque_noise_option(collected):
    config, clean = collected
    noisy = collect_dataset(CollectionConfig(duration=2.0, seed=3, torque_noise_std=1.0, **NARROW), progress=False)
    again = collect_dataset(CollectionConfig(duration=2.0, seed=3, torque_noise_std=1.0, **NARROW), progress=False)
    for k in ("q", "v", "vdot"):
        assert np.array_equal(getattr(noisy, k), getattr(clean, k))  # noise only on the logged torque
    assert np.array_equal(noisy.tau, again.tau)
    d = (noisy.tau - clean.tau).ravel()
    assert d.size == len(clean) * N
    assert 0.9 < np.std(d) < 1.1, np.std(d)
    assert abs(np.mean(d)) < 4.0 / np.sqrt(d.size)
    # uncorrelated across joints and time
    D = (noisy.tau - clean.tau)
    assert np.max(np.abs(np.corrcoef(D.T) - np.eye(N))) < 0.2
    assert abs(np.corrcoef(D[1:].ravel(), D[:-1].ravel())[0, 1]) < 0.1
    other = collect_dataset(CollectionConfig(duration=2.0, seed=4, torque_noise_std=1.0, **NARROW), progress=False)
    assert not np.allclose(other.tau, noisy.tau)


def test_collect_dataset_rejects_bad_config():
    with pytest.raises(ValueError, match="downsample"):
        collect_dataset(CollectionConfig(duration=0.1, downsample=0), progress=False)
    with pytest.raises(ValueError, match="limit_margin"):
        collect_dataset(CollectionConfig(duration=0.1, limit_margin=3.0), progress=False)


COLLECTION = [
    (dict(torque_noise_std=-1.0), ValueError, "torque_noise_std"),
    (dict(torque_noise_std=float("nan")), ValueError, "torque_noise_std"),
    (dict(downsample=2.5), TypeError, "downsample"),
    (dict(downsample=0), ValueError, "downsample"),
    (dict(kp=-1500.0), ValueError, "kp"),
    (dict(limit_margin=-1.0), ValueError, "limit_margin"),
    (dict(center=[np.nan] * N), ValueError, "center"),
    (dict(duration=0.0), ValueError, "duration"),
]


@pytest.mark.parametrize("kwargs, error, message", COLLECTION, ids=[str(k) for k, _, _ in COLLECTION])
def test_collection_config_refuses_bad_settings(kwargs, error, message):
    with pytest.raises(error, match=message):
        CollectionConfig(**kwargs)


def test_numpy_numbers_are_accepted_and_stored_as_python_numbers():
    """numpy scalars and 0-d arrays are numbers too; the config keeps Python numbers, because it goes
    into JSON metadata and cache keys."""
    config = CollectionConfig(duration=np.float32(2.0), seed=np.int64(3), kp=np.float32(1500), downsample=np.int64(10),
                              plant=PlantOptions(time_step=np.float32(1e-3), joint_damping=np.array(0.5)))
    assert type(config.seed) is int and type(config.kp) is float and type(config.plant.time_step) is float
    json.dumps(config.to_meta(), allow_nan=False)


def test_collecting_on_a_robot_with_nothing_added_is_collecting_on_the_nominal_robot(collected):
    """``world=TrueWorld(TrueRobot())`` (gpfl_drake.mismatch) builds the same plant and loop: the same samples, bit for bit."""
    from gpfl_drake.mismatch import SensorNoise, TrueRobot
    from gpfl_drake.mismatch.world import TrueWorld

    config, ds = collected
    again = collect_dataset(config, progress=False, world=TrueWorld(TrueRobot()))
    for column in ("q", "v", "vdot", "tau"):
        assert np.array_equal(getattr(again, column), getattr(ds, column)), column
    assert again.plant_fingerprint == ds.plant_fingerprint == again.meta["nominal_fingerprint"]
    noisy = TrueRobot(noise=SensorNoise(torque_std=0.1))
    with pytest.raises(ValueError, match="torque noise is given twice"):
        collect_dataset(CollectionConfig(duration=0.1, torque_noise_std=0.1), progress=False, world=TrueWorld(noisy))


def test_noisy_collection_is_reproducible_by_seed():
    from gpfl_drake.mismatch import SensorNoise, TrueRobot
    from gpfl_drake.mismatch.world import TrueWorld

    robot = TrueWorld(TrueRobot(noise=SensorNoise(torque_std=0.2, position_std=1e-5, velocity_std=1e-4, seed=1)))
    a, b = (collect_dataset(CollectionConfig(duration=0.3, seed=4), progress=False, world=robot) for _ in range(2))
    for column in ("q", "v", "vdot", "tau"):
        assert np.array_equal(getattr(a, column), getattr(b, column)), column
    c = collect_dataset(CollectionConfig(duration=0.3, seed=4), progress=False, world=TrueWorld(TrueRobot(noise=SensorNoise(seed=1))))
    assert 0 < np.std(a.tau - c.tau) < 1.0 and 0 < np.abs(a.q - c.q).max() < 1e-3
