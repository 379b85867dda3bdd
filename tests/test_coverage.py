"""Tests of gpfl_drake.coverage: per-joint position ranges, the fractions of reference states inside
the data's ranges (against closed forms), the limit margin, and the smallest covering candidate."""

import numpy as np
import pytest

from gpfl_drake.coverage import Coverage, coverage, smallest_covering

# One full period of q_j = c_j + a_j sin(2π t), on a fine uniform grid.
T = np.linspace(0.0, 1.0, 200_001)[:-1]
C, A = np.array([0.5, -1.0]), np.array([0.4, 0.2])
RQ = C + A * np.sin(2 * np.pi * T)[:, None]
RV = A * 2 * np.pi * np.cos(2 * np.pi * T)[:, None]
LOWER, UPPER = np.array([-3.0, -3.0]), np.array([3.0, 3.0])


def box(low, high, speed, k=11):
    """Data on a grid over the box [low, high] per joint, velocities in [−speed, speed]."""
    low, high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
    speed = np.broadcast_to(np.asarray(speed, dtype=float), low.shape)
    return np.linspace(low, high, k), np.linspace(-speed, speed, k)


def test_ranges_and_fractions_against_closed_forms():
    # data spanning the whole range on joint 2, half of it (c ± a/2) on joint 1
    dq, dv = box(C - A * [0.5, 1.0], C + A, 2 * np.pi * A)
    cov = coverage(RQ, RV, dq, dv, LOWER, UPPER)
    np.testing.assert_allclose(cov.target_low, C - A, rtol=0, atol=1e-12)
    np.testing.assert_allclose(cov.target_high, C + A, rtol=0, atol=1e-12)
    np.testing.assert_allclose(cov.reference_speed, 2 * np.pi * A, rtol=1e-12)
    assert cov.covered.tolist() == [False, True] and not cov.positions_covered
    # joint 1 is inside while sin ≥ −1/2: 1 − (time with sin < −1/2) = 1 − 1/3 = 2/3 of the period
    assert cov.inside_positions == pytest.approx(2 / 3, abs=1e-4)
    assert cov.inside_states == pytest.approx(2 / 3, abs=1e-4)  # the speeds are covered exactly
    # half the speed range on both joints: |cos| ≤ 1/2 for 1/3 of the period, independent of joint 1's position
    slow = coverage(RQ, RV, *box(C - A, C + A, np.pi * A), LOWER, UPPER)
    assert slow.positions_covered and slow.inside_positions == 1.0
    assert slow.inside_states == pytest.approx(1 / 3, abs=1e-4)


def test_targets_stop_a_margin_inside_the_joint_limits():
    """A reference that comes closer than ``margin`` to a limit needs data only up to that margin."""
    upper = np.array([0.85, 3.0])  # joint 1 peaks at 0.9, past the limit minus 0.1
    dq, dv = box(C - A, np.array([0.75, -0.8]), 3.0)
    cov = coverage(RQ, RV, dq, dv, LOWER, upper, margin=0.1)
    assert cov.target_high[0] == pytest.approx(0.75) and cov.target_high[1] == pytest.approx(-0.8)
    assert cov.positions_covered
    assert not coverage(RQ, RV, dq, dv, LOWER, upper, margin=0.05).covered[0]
    record = cov.to_dict()
    assert record["covered"] == [True, True] and record["target_high"][0] == pytest.approx(0.75)
    assert "| 1 |" in cov.table(C) and "**no**" not in cov.table(C)


def test_bad_inputs_are_refused_by_name():
    dq, dv = box(C - A, C + A, 3.0)
    with pytest.raises(ValueError, match="reference"):
        coverage(RQ, RV[:, :1], dq, dv, LOWER, UPPER)
    with pytest.raises(ValueError, match="data.*finite"):
        coverage(RQ, RV, np.full_like(dq, np.nan), dv, LOWER, UPPER)
    with pytest.raises(ValueError, match="joints"):
        coverage(RQ, RV, dq[:, :1], dv[:, :1], LOWER, UPPER)
    with pytest.raises(ValueError, match="margin"):
        coverage(RQ, RV, dq, dv, LOWER, UPPER, margin=-0.1)
    with pytest.raises(ValueError, match="no room"):
        coverage(RQ, RV, dq, dv, LOWER, UPPER, margin=3.0)


def test_smallest_covering_returns_the_first_candidate_that_covers():
    def of(width):  # data of half-width `width` around C: covers from width ≥ max(A) = 0.4
        return coverage(RQ, RV, *box(C - width, C + width, 3.0), LOWER, UPPER)

    assert smallest_covering([0.1, 0.2, 0.3, 0.4, 0.5], of) == 0.4
    assert isinstance(of(0.4), Coverage)
    with pytest.raises(ValueError, match=r"joints \[1\]"):
        smallest_covering([0.1, 0.3], of)
    with pytest.raises(ValueError, match="increase"):
        smallest_covering([0.5, 0.4], of)
    with pytest.raises(ValueError, match="at least one"):
        smallest_covering([], of)
