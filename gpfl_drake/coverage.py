"""Do training data cover the states a tracking reference visits? (numpy, no pydrake)

A GP model of the inverse dynamics is trustworthy near its training inputs; a controller that
follows a reference into positions the data never reached runs on extrapolation (the GIP's ``M̂``
turns indefinite there, docs/results.md). :func:`coverage` compares, joint by joint, the positions
(and speeds) that a set of reference trajectories visits with those of a data set, and
:func:`smallest_covering` finds the smallest excitation that covers them: the rule by which the
study's default data protocol is chosen (:class:`~gpfl_drake.app.learning.LearningConfig`).

Positions are the criterion; speeds are reported beside them. A data-collection excitation
filtered at 1 Hz reaches a few rad/s, the paper's reference up to 13 rad/s (reference seed 3), and
the inverse dynamics are exactly quadratic in q̇ and linear in q̈ (what the GIP kernel encodes),
while their dependence on q is what the data must pin down.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gpfl_drake.validation import real, real_vector


def _states(q, v, what: str) -> tuple[np.ndarray, np.ndarray]:
    q, v = np.atleast_2d(np.asarray(q, dtype=float)), np.atleast_2d(np.asarray(v, dtype=float))
    if q.ndim != 2 or q.shape != v.shape or q.shape[0] < 1:
        raise ValueError(f"{what}: positions and velocities must share one shape [T ≥ 1, n], got {q.shape} and {v.shape}")
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
        raise ValueError(f"{what}: positions and velocities must be finite")
    return q, v


@dataclass(frozen=True)
class Coverage:
    """Per joint, the positions and speeds that references visit against those of a data set.

    Attributes
    ----------
    target_low, target_high : ndarray [n]
        Positions to cover [rad]: the lowest and highest the references visit, each brought to
        ``margin`` inside the joint limits where it comes closer to one.
    data_low, data_high : ndarray [n]
        The data's lowest and highest positions [rad].
    reference_speed, data_speed : ndarray [n]
        The largest ``|q̇|`` the references reach and that the data hold [rad/s].
    inside_positions : float
        Fraction of reference samples whose position lies in the data's range on every joint.
    inside_states : float
        Fraction of reference samples whose position and velocity lie in the data's ranges on
        every joint.
    """

    target_low: np.ndarray
    target_high: np.ndarray
    data_low: np.ndarray
    data_high: np.ndarray
    reference_speed: np.ndarray
    data_speed: np.ndarray
    inside_positions: float
    inside_states: float

    @property
    def covered(self) -> np.ndarray:
        """Per joint: the data's positions span the target range ``[n]`` (bool)."""
        return (self.data_low <= self.target_low) & (self.data_high >= self.target_high)

    @property
    def positions_covered(self) -> bool:
        """Every joint's target range is spanned by the data."""
        return bool(np.all(self.covered))

    def to_dict(self) -> dict:
        """JSON-able: every attribute as lists, and ``covered``."""
        out = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()}
        return {**out, "covered": self.covered.tolist()}

    def table(self, center=None) -> str:
        """Markdown, one row per joint; positions relative to ``center`` [n] when given."""
        c = np.zeros_like(self.target_low) if center is None else real_vector(center, "center", len(self.target_low))
        rel = "q − q0" if center is not None else "q"
        lines = [f"| joint | reference {rel} [rad] (to cover) | data {rel} [rad] | covered | reference max |q̇| [rad/s] | data max |q̇| [rad/s] |",
                 "|---|---|---|---|---|---|"]
        for j in range(len(c)):
            lines.append(f"| {j + 1} | {self.target_low[j] - c[j]:+.3f} … {self.target_high[j] - c[j]:+.3f} | "
                         f"{self.data_low[j] - c[j]:+.3f} … {self.data_high[j] - c[j]:+.3f} | {'yes' if self.covered[j] else '**no**'} | "
                         f"{self.reference_speed[j]:.1f} | {self.data_speed[j]:.1f} |")
        lines.append(f"\nreference samples inside the data's position range on every joint: {100 * self.inside_positions:.1f} %; "
                     f"inside its position and velocity ranges: {100 * self.inside_states:.1f} %")
        return "\n".join(lines)


def coverage(reference_q, reference_v, data_q, data_v, lower, upper, margin: float = 0.0) -> Coverage:
    """How well data ``(data_q, data_v)`` [N, n] cover reference states ``(reference_q, reference_v)`` [T, n].

    ``lower, upper`` [n]: the joint limits; a target position closer than ``margin`` to one is
    brought to ``margin`` inside it (data collection keeps that far from the limits).
    """
    rq, rv = _states(reference_q, reference_v, "reference")
    dq, dv = _states(data_q, data_v, "data")
    n = rq.shape[1]
    if dq.shape[1] != n:
        raise ValueError(f"reference has {n} joints, data {dq.shape[1]}")
    lower, upper = real_vector(lower, "lower", n), real_vector(upper, "upper", n)
    margin = real(margin, "margin", nonnegative=True)
    if np.any(upper - lower <= 2 * margin):
        raise ValueError(f"margin {margin} leaves no room between the joint limits")
    lo, hi = dq.min(axis=0), dq.max(axis=0)
    in_q = np.all((rq >= lo) & (rq <= hi), axis=1)
    in_v = np.all((rv >= dv.min(axis=0)) & (rv <= dv.max(axis=0)), axis=1)
    return Coverage(
        target_low=np.maximum(rq.min(axis=0), lower + margin), target_high=np.minimum(rq.max(axis=0), upper - margin),
        data_low=lo, data_high=hi, reference_speed=np.abs(rv).max(axis=0), data_speed=np.abs(dv).max(axis=0),
        inside_positions=float(in_q.mean()), inside_states=float(np.mean(in_q & in_v)))


def smallest_covering(candidates, coverage_of):
    """The first of ``candidates`` (in increasing order) whose ``coverage_of(candidate)`` covers
    every joint's positions (:attr:`Coverage.positions_covered`); ValueError if none does."""
    candidates = list(candidates)
    if not candidates:
        raise ValueError("smallest_covering needs at least one candidate")
    if any(b <= a for a, b in zip(candidates, candidates[1:])):
        raise ValueError(f"candidates must increase, got {candidates}")
    for candidate in candidates:
        result = coverage_of(candidate)
        if result.positions_covered:
            return candidate
    missing = np.flatnonzero(~result.covered) + 1
    raise ValueError(f"none of the candidates up to {candidates[-1]!r} covers the positions of joints {missing.tolist()}")
