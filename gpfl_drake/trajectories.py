"""Reference trajectories (no pydrake): the paper's tracking reference and the random
excitation used to collect training data.

A trajectory is anything with ``evaluate(t) -> (r, rdot, rddot)`` (each [n]) and a ``num_joints``.
"""

from __future__ import annotations

from dataclasses import dataclass

import math

import numpy as np
from scipy import signal

from gpfl_drake.dynamics import all_finite
from gpfl_drake.validation import integer, real, real_vector


@dataclass(frozen=True)
class PaperReference:
    """``r_j(t) = q0_j + A t sin(2π F_j t)`` with exact derivatives (paper Section V-B).

    Attributes
    ----------
    q0 : ndarray [n]
        Start configuration (the paper's formula is the special case q0 = 0).
    frequencies : ndarray [n]
        ``F_j`` [Hz]; :meth:`from_seed` draws them from N(0.5, 1) as the paper does.
    amplitude_rate : float
        ``A`` [rad/s], 0.165 in the paper.
    """

    q0: np.ndarray
    frequencies: np.ndarray
    amplitude_rate: float = 0.165

    #: Grid points evaluated at once by :meth:`check_limits` (its memory bound: 3 × 7 × 8 B × this).
    CHECK_CHUNK = 100_000

    def __post_init__(self):
        try:
            q0 = np.asarray(self.q0, dtype=float)
            F = np.asarray(self.frequencies, dtype=float)
            A = float(self.amplitude_rate)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"PaperReference needs numbers for q0, frequencies and amplitude_rate: {exc}") from None
        if q0.ndim != 1 or F.shape != q0.shape:
            raise ValueError(f"q0 {q0.shape} and frequencies {F.shape} must be vectors of one length")
        if not (np.all(np.isfinite(q0)) and np.all(np.isfinite(F)) and np.isfinite(A)):
            raise ValueError("reference parameters must be finite")
        object.__setattr__(self, "amplitude_rate", A)
        object.__setattr__(self, "q0", q0)
        object.__setattr__(self, "frequencies", F)

    @classmethod
    def from_seed(cls, q0, seed: int, mean: float = 0.5, std: float = 1.0, amplitude_rate: float = 0.165):
        """Draw ``F_j ~ N(mean, std²)`` with ``numpy.random.default_rng(seed)``."""
        q0 = np.asarray(q0, dtype=float)
        F = np.random.default_rng(seed).normal(mean, std, size=q0.shape[0])
        return cls(q0=q0, frequencies=F, amplitude_rate=amplitude_rate)

    @property
    def num_joints(self) -> int:
        return self.q0.shape[0]

    def evaluate(self, t):
        """``(r, rdot, rddot)`` at time ``t`` (a scalar → [n] each; an array [T] → [T, n] each)."""
        A, w = self.amplitude_rate, 2 * np.pi * self.frequencies
        if isinstance(t, (float, int)) and not isinstance(t, bool):  # a control step's scalar time: no array of it
            if not math.isfinite(t):
                raise ValueError(f"PaperReference.evaluate: time must be finite, got {t}")
            wt = w * t
            s, c = np.sin(wt), np.cos(wt)
            At = A * t  # the operations of the array path below, in its order: the same bits
            r = self.q0 + At * s
            rd = A * s + At * w * c
            rdd = 2 * A * w * c - At * w**2 * s
            return r, rd, rdd
        t = np.asarray(t, dtype=float)[..., None]
        if not all_finite(t):
            raise ValueError(f"PaperReference.evaluate: time must be finite, got {t[..., 0]}")
        s, c = np.sin(w * t), np.cos(w * t)
        r = self.q0 + A * t * s
        rd = A * s + A * t * w * c
        rdd = 2 * A * w * c - A * t * w**2 * s
        return r, rd, rdd

    def check_limits(self, lower, upper, horizon: float, margin: float = 0.0, dt: float = 1e-4) -> None:
        """Raise ValueError if ``r`` leaves ``[lower + margin, upper − margin]`` within ``horizon``.

        Checked on a grid of step ``dt``, in chunks (memory does not grow with the horizon); the
        error names the earliest violation. Between grid points r moves by at most max|ṙ| dt / 2.
        """
        n = self.num_joints
        lower, upper = real_vector(lower, "lower", n), real_vector(upper, "upper", n)
        horizon, dt = real(horizon, "horizon", nonnegative=True), real(dt, "dt", positive=True)
        margin = real(margin, "margin", nonnegative=True)
        lo, hi = lower + margin, upper - margin
        count = int(np.floor(horizon / dt + 0.5)) + 1  # the grid 0, dt, …, horizon
        for start in range(0, count, self.CHECK_CHUNK):  # bounded memory on any horizon
            t = np.arange(start, min(count, start + self.CHECK_CHUNK)) * dt
            r, _, _ = self.evaluate(t)
            bad_lo, bad_hi = r < lo, r > hi
            bad = np.flatnonzero(np.any(bad_lo | bad_hi, axis=0))
            if not bad.size:
                continue
            rows = np.flatnonzero(np.any(bad_lo | bad_hi, axis=1))
            k = int(rows[0])
            j = int(np.flatnonzero(bad_lo[k] | bad_hi[k])[0])
            raise ValueError(
                f"the reference leaves the joint limits: joint {j + 1} reaches {r[k, j]:.4f} at t = {t[k]:.4f} s, "
                f"outside [{lo[j]:.4f}, {hi[j]:.4f}] (F = {self.frequencies[j]:.3f} Hz); "
                "choose another seed, a shorter horizon or a smaller amplitude"
            )


@dataclass(frozen=True)
class SampledTrajectory:
    """A trajectory sampled on a uniform grid ``t_k = k dt`` (r, ṙ, r̈ each [T, n]); ``evaluate`` returns
    the nearest sample (clamped to the ends)."""

    dt: float
    r: np.ndarray
    rd: np.ndarray
    rdd: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "dt", real(self.dt, "SampledTrajectory.dt", positive=True))
        arrays = {k: np.asarray(getattr(self, k), dtype=float) for k in ("r", "rd", "rdd")}
        shapes = {k: a.shape for k, a in arrays.items()}
        if len(set(shapes.values())) != 1 or arrays["r"].ndim != 2 or arrays["r"].shape[0] < 1:
            raise ValueError(f"SampledTrajectory r, rd, rdd must share one shape [T ≥ 1, n]; got {shapes}")
        for k, a in arrays.items():
            if not np.isfinite(a).all():
                raise ValueError(f"SampledTrajectory.{k} has non-finite entries")
            object.__setattr__(self, k, a)

    @property
    def num_joints(self) -> int:
        return self.r.shape[1]

    @property
    def duration(self) -> float:
        return (self.r.shape[0] - 1) * self.dt

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)
        if not all_finite(t):
            raise ValueError(f"SampledTrajectory.evaluate: time must be finite, got {t}")
        k = np.clip(np.round(t / self.dt).astype(int), 0, self.r.shape[0] - 1)
        return self.r[k], self.rd[k], self.rdd[k]


def filtered_noise_reference(
    center,
    amplitude,
    duration: float,
    dt: float,
    seed: int,
    cutoff_hz: float = 1.0,
    measure: str = "peak",
    room=None,
) -> SampledTrajectory:
    """Random excitation of Section V-A: Gaussian noise through a 2nd-order low-pass filter.

    Per joint, white noise is filtered by a 2nd-order Butterworth filter with cut-off
    ``cutoff_hz``, applied forward and backward (zero phase, so the filter adds no lag; the
    magnitude response is squared, −6 dB at the cut-off), then centred and scaled so that
    ``amplitude`` is its largest excursion from ``center`` (``measure="peak"``) or its standard
    deviation (``measure="std"``). Derivatives by central differences of the smooth signal.

    Parameters
    ----------
    center, amplitude : array_like [n]
        Centre [rad] and amplitude per joint (peak or standard deviation, see ``measure``).
    measure : {"peak", "std"}
        What ``amplitude`` is. The paper does not say; "peak" bounds the excursion exactly, "std"
        fixes the signal's spread (its peak over 50 s at 1 Hz is typically 2.5-3.5 standard deviations).
    room : array_like [n] or [2, n], optional
        Largest excursion allowed per joint [rad], the same on both sides ([n]) or below and above
        ``center`` (rows of [2, n]): a joint whose scaled signal would go farther on a side is shrunk
        (its whole signal scaled down, not clipped) so that its excursion on that side is exactly
        that side's room. The reference then stays in ``[center − below, center + above]``.
    """
    center = real_vector(center, "center")
    amplitude = np.broadcast_to(np.asarray(amplitude, dtype=float), center.shape)
    if np.any(amplitude <= 0) or not np.all(np.isfinite(amplitude)):
        raise ValueError(f"amplitude must be positive and finite, got {amplitude}")
    if measure not in ("peak", "std"):
        raise ValueError(f"measure must be 'peak' or 'std', got {measure!r}")
    if room is not None:
        room = np.asarray(room, dtype=float)
        if room.shape not in ((), center.shape, (2, *center.shape)):
            raise ValueError(f"room must be a number, [{center.shape[0]}] or [2, {center.shape[0]}] (below, above), got shape {room.shape}")
        room = np.broadcast_to(room, (2, *center.shape))
        if np.any(~(room > 0)) or not np.all(np.isfinite(room)):
            raise ValueError(f"room must be positive and finite, got {room}")
    duration, dt = real(duration, "duration", positive=True), real(dt, "dt", positive=True)
    cutoff_hz = real(cutoff_hz, "cutoff_hz", positive=True)
    if seed is not None:  # None: numpy's fresh entropy (not reproducible; the library always passes one)
        seed = integer(seed, "seed", minimum=0)
    steps = int(round(duration / dt))
    if steps < 2:
        raise ValueError(f"duration {duration} s must span at least 2 steps of dt = {dt} s")
    if cutoff_hz >= 0.5 / dt:
        raise ValueError(f"cutoff_hz {cutoff_hz} must be below the Nyquist frequency {0.5 / dt} Hz of dt = {dt} s")
    pad = int(round(5.0 / (cutoff_hz * dt)))  # discard filter start-up at both ends
    rng = np.random.default_rng(seed)
    noise = rng.standard_normal((steps + 1 + 2 * pad, center.shape[0]))
    b, a = signal.butter(2, cutoff_hz, fs=1.0 / dt)
    x = signal.filtfilt(b, a, noise, axis=0)[pad : pad + steps + 1]
    x = x - x.mean(axis=0)
    x = x / (np.max(np.abs(x), axis=0) if measure == "peak" else x.std(axis=0))
    scale = amplitude if room is None else np.minimum(amplitude, np.minimum(room[0] / -x.min(axis=0), room[1] / x.max(axis=0)))
    r = center + scale * x
    rd = np.gradient(r, dt, axis=0)
    rdd = np.gradient(rd, dt, axis=0)
    return SampledTrajectory(dt=dt, r=r, rd=rd, rdd=rdd)
