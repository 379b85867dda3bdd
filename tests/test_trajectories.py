"""Tests of gpfl_drake.trajectories: the paper's reference r = q0 + A t sin(2πFt) against finite
differences and the joint limits, the filtered-noise reference of the data collection (exact
amplitude, seeding, spectrum), and their refusal of bad input."""

import re

import numpy as np
import pytest

from gpfl_drake.experiments import TrackingConfig
from gpfl_drake.plant import joint_limits
from helpers import NOMINAL_Q0
from gpfl_drake.trajectories import PaperReference, SampledTrajectory, filtered_noise_reference
from helpers import N


# -- the paper's reference --------------------------------------------------------------------------
def test_paper_reference_batched_evaluate():
    reference = PaperReference.from_seed(NOMINAL_Q0, seed=1)
    t = np.array([0.0, 0.5, 1.25])
    r, rd, rdd = reference.evaluate(t)
    assert r.shape == rd.shape == rdd.shape == (3, N)
    for k, tk in enumerate(t):
        for got, want in zip((r[k], rd[k], rdd[k]), reference.evaluate(tk)):
            np.testing.assert_array_equal(got, want)


def test_paper_reference_scalar_time_gives_the_batched_bits():
    """A control step evaluates one float time; it must give what the batched formula gives, bit for bit,
    and refuse a non-finite time as the batched one does."""
    ref = PaperReference.from_seed(NOMINAL_Q0, seed=5)
    for t in np.random.default_rng(1).uniform(0.0, 60.0, 200):
        for one, row in zip(ref.evaluate(float(t)), ref.evaluate(np.array([t]))):
            np.testing.assert_array_equal(one, row[0])
    for bad in (np.nan, np.inf):
        with pytest.raises(ValueError, match="finite"):
            ref.evaluate(bad)


def test_paper_reference_derivatives_match_finite_differences():
    """Central differences with step h: truncation error h²/6 · max|f'''| on [t − h, t + h], plus
    round-off about eps · max|f| / h. For r = A t sin(ωt): |r'''| <= A ω² (3 + ω t) and
    |r''''| <= A ω³ (4 + ω t), so the tolerance below is a bound, not a fitted number."""
    A = 0.165
    reference = PaperReference(q0=NOMINAL_Q0, frequencies=np.array([0.5, -1.3, 2.2, 0.05, 1.0, 3.0, -0.4]), amplitude_rate=A)
    w = np.abs(2.0 * np.pi * reference.frequencies)
    h = 1e-4
    eps = np.finfo(float).eps
    for t in [0.1, 0.37, 1.0, 2.5, 4.9]:
        r_p, rd_p, _ = reference.evaluate(t + h)
        r_m, rd_m, _ = reference.evaluate(t - h)
        _, rd, rdd = reference.evaluate(t)
        tmax = t + h
        tol_rd = h**2 / 6 * A * w**2 * (3 + w * tmax) + 4 * eps * np.maximum(np.abs(r_p), np.abs(r_m)) / h
        tol_rdd = h**2 / 6 * A * w**3 * (4 + w * tmax) + 4 * eps * np.maximum(np.abs(rd_p), np.abs(rd_m)) / h + 1e-15
        fd_rd = (r_p - r_m) / (2 * h)
        fd_rdd = (rd_p - rd_m) / (2 * h)
        assert np.all(np.abs(fd_rd - rd) <= tol_rd), (t, np.abs(fd_rd - rd), tol_rd)
        assert np.all(np.abs(fd_rdd - rdd) <= tol_rdd), (t, np.abs(fd_rdd - rdd), tol_rdd)


def test_check_limits_names_the_joint_that_leaves(controller_plant):
    lower, upper = joint_limits(controller_plant)
    # Only joint 4 moves (F = 0 elsewhere keeps r = q0): r_4 = −1.2 + t sin(πt) reaches −2.7 at
    # t = 1.5 s, beyond its lower limit −2.094 rad; up to 0.5 s it stays in [−1.2, −0.7].
    F = np.zeros(N)
    F[3] = 0.5
    reference = PaperReference(q0=NOMINAL_Q0, frequencies=F, amplitude_rate=1.0)
    reference.check_limits(lower, upper, horizon=0.5)
    with pytest.raises(ValueError, match=r"joint 4\b"):
        reference.check_limits(lower, upper, horizon=2.0)
    # A large amplitude rate makes the default reference leave the limits as well.
    big = PaperReference.from_seed(NOMINAL_Q0, seed=0, amplitude_rate=5.0)
    with pytest.raises(ValueError, match=r"joint \d"):
        big.check_limits(lower, upper, horizon=5.0)
    # A margin moves the limits inwards: a constant reference 0.05 rad inside the upper limit.
    still = PaperReference(q0=upper - 0.05, frequencies=np.zeros(N), amplitude_rate=0.0)
    still.check_limits(lower, upper, horizon=1.0, margin=0.04)
    with pytest.raises(ValueError, match="joint 1"):
        still.check_limits(lower, upper, horizon=1.0, margin=0.06)


def test_default_reference_stays_within_limits(controller_plant):
    lower, upper = joint_limits(controller_plant)
    reference = TrackingConfig().reference()
    reference.check_limits(lower, upper, 5.0)
    # Independently on a finer grid: the default reference really is inside the limits.
    r, _, _ = reference.evaluate(np.linspace(0.0, 5.0, 50001))
    assert np.all(r > lower) and np.all(r < upper)


def test_paper_reference_rejects_bad_parameters():
    with pytest.raises(ValueError):
        PaperReference(q0=np.zeros(N), frequencies=np.zeros(N - 1))
    with pytest.raises(ValueError):
        PaperReference(q0=np.zeros(N), frequencies=np.full(N, np.nan))


# -- the filtered-noise reference -------------------------------------------------------------------
def test_filtered_noise_reference_amplitude_is_exact():
    amp = np.array([0.3, 0.05, 1.0])
    ref = filtered_noise_reference(np.zeros(3), amp, duration=4.0, dt=1e-3, seed=1)
    assert ref.r.shape == (4001, 3)
    assert np.array_equal(np.max(np.abs(ref.r), axis=0), amp)
    center = NOMINAL_Q0[:3] + np.array([0.0, 0.0, 0.7])
    ref = filtered_noise_reference(center, amp, duration=4.0, dt=1e-3, seed=1)
    np.testing.assert_allclose(np.max(np.abs(ref.r - center), axis=0), amp, rtol=0, atol=4e-16)
    assert np.all(np.abs(ref.r - center) <= amp + 4e-16)
    # derivatives are consistent with r
    np.testing.assert_allclose(ref.rd[1:-1], (ref.r[2:] - ref.r[:-2]) / 2e-3, rtol=1e-12, atol=1e-12)


def test_filtered_noise_reference_std_measure_and_room():
    """``measure="std"``: the signal's standard deviation is the amplitude; a joint whose peak would
    pass ``room`` is scaled down (not clipped) to peak exactly at ``room``; the peak measure with a
    room equals the peak measure at min(amplitude, room)."""
    amp = np.array([0.3, 0.3, 0.3])
    room = np.array([2.0, 0.5, 0.1])
    free = filtered_noise_reference(np.zeros(3), amp, duration=20.0, dt=1e-3, seed=4, measure="std")
    np.testing.assert_allclose(free.r.std(axis=0), amp, rtol=1e-12)
    peak_in_std = np.max(np.abs(free.r), axis=0) / amp
    assert np.all(peak_in_std > 1.5) and np.all(peak_in_std < 5.0), peak_in_std  # a Gaussian-like signal
    ref = filtered_noise_reference(np.zeros(3), amp, duration=20.0, dt=1e-3, seed=4, measure="std", room=room)
    peak = np.max(np.abs(ref.r), axis=0)
    shrunk = peak_in_std * amp > room
    assert shrunk.tolist() == [False, True, True]
    np.testing.assert_allclose(peak[shrunk], room[shrunk], rtol=1e-14)
    np.testing.assert_array_equal(ref.r[:, ~shrunk], free.r[:, ~shrunk])
    # scaled, not clipped: the shape of a shrunk joint is the free one's
    np.testing.assert_allclose(ref.r[:, 1] / peak[1], free.r[:, 1] / np.max(np.abs(free.r[:, 1])), rtol=1e-13, atol=1e-15)
    a = filtered_noise_reference(np.zeros(3), amp, 4.0, 1e-3, seed=1, room=room)
    b = filtered_noise_reference(np.zeros(3), np.minimum(amp, room), 4.0, 1e-3, seed=1)
    np.testing.assert_allclose(a.r, b.r, rtol=1e-15, atol=1e-17)
    # a room per side: each joint is shrunk by its tighter side, which it then reaches exactly
    below, above = np.array([2.0, 0.5, 0.2]), np.array([0.1, 2.0, 0.2])
    sided = filtered_noise_reference(np.zeros(3), amp, duration=20.0, dt=1e-3, seed=4, measure="std", room=[below, above])
    scale = np.minimum(amp, np.minimum(below / -free.r.min(axis=0), above / free.r.max(axis=0)) * amp)
    np.testing.assert_allclose(sided.r, free.r / amp * scale, rtol=1e-13, atol=1e-16)
    assert np.all(sided.r.min(axis=0) >= -below - 1e-15) and np.all(sided.r.max(axis=0) <= above + 1e-15)
    assert sided.r[:, 0].max() == pytest.approx(0.1, rel=1e-13)  # joint 1: 0.1 above binds, 2.0 below does not
    with pytest.raises(ValueError, match="room must be"):
        filtered_noise_reference(np.zeros(3), amp, 4.0, 1e-3, seed=1, room=np.ones((3, 3)))
    with pytest.raises(ValueError, match="measure"):
        filtered_noise_reference(np.zeros(3), amp, 4.0, 1e-3, seed=1, measure="rms")
    with pytest.raises(ValueError, match="room"):
        filtered_noise_reference(np.zeros(3), amp, 4.0, 1e-3, seed=1, room=[0.1, 0.0, 0.1])


def test_filtered_noise_reference_is_seeded():
    a = filtered_noise_reference(np.zeros(2), 0.3, 3.0, 1e-3, seed=7)
    b = filtered_noise_reference(np.zeros(2), 0.3, 3.0, 1e-3, seed=7)
    c = filtered_noise_reference(np.zeros(2), 0.3, 3.0, 1e-3, seed=8)
    assert np.array_equal(a.r, b.r) and np.array_equal(a.rd, b.rd) and np.array_equal(a.rdd, b.rdd)
    assert not np.allclose(a.r, c.r, atol=1e-3)


@pytest.mark.parametrize("cutoff", [1.0, 0.5])
def test_filtered_noise_reference_is_low_pass(cutoff):
    dt = 1e-3
    ref = filtered_noise_reference(np.zeros(4), 0.3, 20.0, dt, seed=2, cutoff_hz=cutoff)
    x = ref.r - ref.r.mean(axis=0)
    power = np.abs(np.fft.rfft(x, axis=0)) ** 2
    freq = np.fft.rfftfreq(x.shape[0], dt)
    low = power[freq <= 2.0 * cutoff].sum(axis=0) / power.sum(axis=0)
    assert np.all(low > 0.99), low  # a zero-phase 2nd-order Butterworth: |H|^4 falls ~24 dB/oct
    # ... and not trivially constant: energy reaches up to the cut-off
    mid = power[(freq > 0.25 * cutoff) & (freq <= 2.0 * cutoff)].sum(axis=0) / power.sum(axis=0)
    assert np.all(mid > 0.2), mid
    # white noise would put only 2 cutoff / (fs/2) of its energy below 2 cutoff: the check can fail
    white = np.random.default_rng(0).standard_normal(x.shape)
    pw = np.abs(np.fft.rfft(white, axis=0)) ** 2
    assert np.all(pw[freq <= 2.0 * cutoff].sum(axis=0) / pw.sum(axis=0) < 0.05)


def test_filtered_noise_reference_rejects_bad_amplitude():
    with pytest.raises(ValueError, match="amplitude"):
        filtered_noise_reference(np.zeros(2), [0.3, 0.0], 1.0, 1e-3, seed=0)
    with pytest.raises(ValueError, match="amplitude"):
        filtered_noise_reference(np.zeros(2), np.nan, 1.0, 1e-3, seed=0)


def test_trajectories_refuse_bad_input():
    r = np.zeros((5, N))
    with pytest.raises(ValueError, match="share one shape"):
        SampledTrajectory(0.1, r, r[:4], r)
    for dt in (0.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="dt"):
            SampledTrajectory(dt, r, r, r)
    with pytest.raises(ValueError, match="non-finite"):
        SampledTrajectory(0.1, np.full((5, N), np.nan), r, r)
    with pytest.raises(ValueError, match="time must be finite"):
        SampledTrajectory(0.1, r, r, r).evaluate(np.nan)
    ref = PaperReference.from_seed(np.zeros(N), 0)
    with pytest.raises(ValueError, match="time must be finite"):
        ref.evaluate(np.nan)
    with pytest.raises(ValueError, match="lower has non-finite"):
        ref.check_limits(np.full(N, np.nan), np.full(N, np.nan), 1.0)
    with pytest.raises(ValueError, match="horizon"):
        ref.check_limits(-np.ones(N), np.ones(N), -1.0)
    with pytest.raises(TypeError, match="amplitude_rate"):
        PaperReference(np.zeros(N), np.zeros(N), amplitude_rate="fast")
    for kwargs, message in ((dict(duration=-1.0), "duration"), (dict(duration=1e-4), "at least 2 steps"), (dict(dt=0.0), "dt"),
                            (dict(cutoff_hz=0.0), "cutoff_hz"), (dict(cutoff_hz=600.0), "Nyquist"), (dict(center=[np.nan] * N), "center")):
        args = dict(center=np.zeros(N), amplitude=0.3, duration=1.0, dt=1e-3, seed=0) | kwargs
        with pytest.raises(ValueError, match=message):
            filtered_noise_reference(**args)


def test_check_limits_runs_in_bounded_memory_on_a_long_horizon():
    """The check walks the horizon in chunks: a 200 s horizon at its 0.1 ms grid (2 million points)
    peaks far below the ~700 MB that evaluating it at once takes, and the earliest violation is named."""
    import tracemalloc

    slow = PaperReference(NOMINAL_Q0, np.full(N, 0.01), amplitude_rate=1e-4)  # stays within ±0.02 rad
    lower, upper = NOMINAL_Q0 - 1.0, NOMINAL_Q0 + 1.0
    tracemalloc.start()
    try:
        slow.check_limits(lower, upper, 200.0)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 100 * 2**20
    late = upper.copy()
    late[3] = NOMINAL_Q0[3] + 0.005  # joint 4 crosses late, in a later chunk
    with pytest.raises(ValueError, match=r"joint 4 reaches .* at t = (\d+\.\d+) s") as err:
        slow.check_limits(lower, late, 200.0)
    t = float(re.search(r"at t = (\d+\.\d+) s", str(err.value)).group(1))
    r, _, _ = slow.evaluate(np.arange(0, round(t / 1e-4) + 1) * 1e-4)
    assert np.all(r[:-1, 3] <= late[3]) and r[-1, 3] > late[3]  # the earliest grid point past the limit
