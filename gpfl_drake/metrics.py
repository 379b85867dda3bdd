"""Metrics of model accuracy and tracking (numpy, no pydrake)."""

from __future__ import annotations

import numpy as np

#: A run has failed when any joint's tracking error exceeds this bound [rad] (14.3°).
FAILURE_BOUND = 0.25


def nmse_percent(prediction: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Normalized MSE per column, in percent: ``100 · mean((ŷ − y)²) / var(y)`` (paper Section V-A)."""
    prediction, target = np.asarray(prediction), np.asarray(target)
    if prediction.shape != target.shape:
        raise ValueError(f"prediction {prediction.shape} and target {target.shape} differ in shape")
    constant = np.flatnonzero(np.var(target, axis=0) == 0)
    if constant.size:
        raise ValueError(f"target column(s) {constant.tolist()} are constant: nMSE is undefined")
    return 100.0 * np.mean((prediction - target) ** 2, axis=0) / np.var(target, axis=0)


def tracking_metrics(t, error, tau, transient: float = 1.0, bound: float = FAILURE_BOUND) -> dict:
    """Per-joint tracking metrics of one run.

    Returns a JSON-able dict: ``rms_error``, ``max_error``, ``max_error_after`` (max |e| for
    t > ``transient``), ``peak_torque``, ``rms_torque`` (lists over joints, rad and N·m),
    ``failed`` (any |e| > ``bound`` at any time) and ``failure_time`` (first such t, or None).
    """
    t, error, tau = np.asarray(t), np.asarray(error), np.asarray(tau)
    abs_e = np.abs(error)
    late = t > transient
    exceeded = np.any(abs_e > bound, axis=1) | ~np.all(np.isfinite(error), axis=1)
    first = int(np.argmax(exceeded)) if np.any(exceeded) else None
    return {
        "rms_error": np.sqrt(np.mean(error**2, axis=0)).tolist(),
        "max_error": abs_e.max(axis=0).tolist(),
        "max_error_after": abs_e[late].max(axis=0).tolist() if np.any(late) else [None] * error.shape[1],
        "peak_torque": np.abs(tau).max(axis=0).tolist(),
        "rms_torque": np.sqrt(np.mean(tau**2, axis=0)).tolist(),
        "failed": first is not None,
        "failure_time": float(t[first]) if first is not None else None,
        "failure_bound": bound,
        "transient": transient,
    }
