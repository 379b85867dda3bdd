"""Inverse-dynamics data sets: a plain container, saved as npz with no pickled objects (no pydrake).

Glossary: ``q, v, vdot, tau`` are ``[N, n]``; ``X = [q, v, vdot]`` is the GP input ``[N, 3n]``.

File format 2 stores the joint types and the plant fingerprint as header fields of their own;
files of format 1 carry them in ``meta`` (``meta["joint_types"]``, ``meta["plant_fingerprint"]``),
from where :meth:`InverseDynamicsDataset.load` reads them.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gpfl_drake import npzfile

FORMAT = "gpfl_drake.dataset"
FORMAT_VERSION = 2
#: The joint types a data set may record (those :func:`gpfl_drake.plant.joint_types` reports).
JOINT_TYPES = ("revolute", "prismatic")
#: Fields that files of format 1 kept in ``meta``.
_FIELDS_ONCE_IN_META = ("joint_types", "plant_fingerprint")


class DataFileError(ValueError):
    """A data-set file that cannot be read: truncated, corrupt, invalid, or of an unknown format."""


def central_difference(v: np.ndarray, dt: float) -> np.ndarray:
    """``q̈_t = (q̇_{t+1} − q̇_{t−1}) / (2 δT)`` for interior samples; ``[T − 2, n]`` (paper Section V)."""
    return (v[2:] - v[:-2]) / (2.0 * dt)


def _check_columns(path):
    """``check`` for :func:`gpfl_drake.npzfile.read`: refuse columns not declared as float64 before
    any is read (converting those of a smaller dtype would take up to 8 times the bytes the size cap
    counts)."""

    def check(header: dict, declared: dict) -> None:
        wrong = {k: str(declared[k][1]) for k in ("q", "v", "vdot", "tau") if k in declared and declared[k][1] != np.float64}
        if wrong:
            raise DataFileError(f"{path}: columns {list(wrong)} are not real float64 numbers (dtypes {wrong})")

    return check


@dataclass
class InverseDynamicsDataset:
    """Samples of ``(q, q̇, q̈) → τ`` with their provenance.

    Attributes
    ----------
    q, v, vdot, tau : ndarray [N, n]
    dt : float
        Time between consecutive samples [s] (after any down-sampling).
    joint_names : tuple of str
    meta : dict
        JSON-able provenance: seeds, options, how accelerations were obtained. Not the joint types
        or the plant fingerprint: those are fields of their own.
    joint_types : tuple of str, optional
        ``"revolute"`` or ``"prismatic"`` per joint, in velocity order (:func:`gpfl_drake.plant.joint_types`);
        None if unknown. The GIP kernel needs them (:func:`gpfl_drake.gp_model.train_inverse_dynamics`).
    plant_fingerprint : str, optional
        :func:`gpfl_drake.plant.plant_fingerprint` of the robot the samples come from; None if unknown.
        A model trained on the data set records it.
    """

    q: np.ndarray
    v: np.ndarray
    vdot: np.ndarray
    tau: np.ndarray
    dt: float
    joint_names: tuple[str, ...]
    meta: dict = field(default_factory=dict)
    joint_types: tuple[str, ...] | None = None
    plant_fingerprint: str | None = None

    def __post_init__(self):
        for k in ("q", "v", "vdot", "tau"):
            if np.iscomplexobj(getattr(self, k)):
                raise TypeError(f"data set column {k} is complex; it must be real")
        arrays = {k: np.ascontiguousarray(getattr(self, k), dtype=float) for k in ("q", "v", "vdot", "tau")}
        shapes = {k: a.shape for k, a in arrays.items()}
        if len(set(shapes.values())) != 1 or arrays["q"].ndim != 2:
            raise ValueError(f"q, v, vdot, tau must share one shape [N, n]; got {shapes}")
        if isinstance(self.dt, (bool, np.bool_)) or not (isinstance(self.dt, (int, float, np.floating, np.integer))
                                                        and np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be a positive finite number of seconds, got {self.dt!r}")
        self.dt = float(self.dt)
        if arrays["q"].shape[0] < 1:
            raise ValueError("the data set has no samples")
        if isinstance(self.joint_names, str) or not all(isinstance(name, str) for name in self.joint_names):
            raise TypeError(f"joint_names must be a sequence of str, got {self.joint_names!r}")
        if len(set(self.joint_names)) != len(self.joint_names):
            raise ValueError(f"joint_names must be distinct, got {tuple(self.joint_names)}")
        if arrays["q"].shape[1] != len(self.joint_names):
            raise ValueError(f"{len(self.joint_names)} joint names for {arrays['q'].shape[1]} columns")
        if not isinstance(self.meta, dict):
            raise TypeError(f"meta must be a dict, got {type(self.meta).__name__}")
        for key in _FIELDS_ONCE_IN_META:
            if key in self.meta:
                raise ValueError(f"meta[{key!r}] is not metadata but a field of the data set: pass {key}=… instead")
        if self.joint_types is not None:
            if isinstance(self.joint_types, str) or not all(isinstance(t, str) and t in JOINT_TYPES for t in self.joint_types):
                raise ValueError(f"joint_types must name one of {JOINT_TYPES} per joint, got {self.joint_types!r}")
            if len(self.joint_types) != arrays["q"].shape[1]:
                raise ValueError(f"{len(self.joint_types)} joint types for {arrays['q'].shape[1]} joints")
            self.joint_types = tuple(self.joint_types)
        if self.plant_fingerprint is not None and not (isinstance(self.plant_fingerprint, str) and self.plant_fingerprint):
            raise TypeError(f"plant_fingerprint must be a non-empty str (gpfl_drake.plant.plant_fingerprint) or None, "
                            f"got {self.plant_fingerprint!r}")
        try:
            json.dumps(self.meta, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"meta must be JSON-serializable (it is stored in the file header): {exc}") from None
        for k, a in arrays.items():
            if not np.all(np.isfinite(a)):
                raise ValueError(f"data set column {k} has non-finite entries")
            setattr(self, k, a)
        self.joint_names = tuple(self.joint_names)

    def __len__(self) -> int:
        return self.q.shape[0]

    @property
    def num_joints(self) -> int:
        return self.q.shape[1]

    @property
    def X(self) -> np.ndarray:
        """GP inputs ``[q, q̇, q̈]``, ``[N, 3n]``."""
        return np.hstack([self.q, self.v, self.vdot])

    def subset(self, index) -> "InverseDynamicsDataset":
        """The samples ``index`` (an index or mask into the N samples), with this data set's provenance."""
        return dataclasses.replace(self, q=self.q[index], v=self.v[index], vdot=self.vdot[index], tau=self.tau[index], meta=dict(self.meta))

    def sample(self, size: int, seed: int) -> "InverseDynamicsDataset":
        """``size`` samples drawn at random without replacement by ``numpy.random.default_rng(seed)``,
        kept in their order (:meth:`subset`); all of them when ``size`` is at least their number."""
        if size >= len(self):
            return self
        return self.subset(np.sort(np.random.default_rng(seed).choice(len(self), size, replace=False)))

    def save(self, path) -> Path:
        """Write an npz file (arrays and a JSON header; nothing that executes on load)."""
        header = {"format": FORMAT, "format_version": FORMAT_VERSION, "dt": self.dt, "joint_names": list(self.joint_names),
                  "joint_types": None if self.joint_types is None else list(self.joint_types),
                  "plant_fingerprint": self.plant_fingerprint, "meta": self.meta}
        return npzfile.write(path, header, {"q": self.q, "v": self.v, "vdot": self.vdot, "tau": self.tau})

    @classmethod
    def load(cls, path) -> "InverseDynamicsDataset":
        """Read a file written by :meth:`save` (or, of format 1, by an earlier version: the joint types
        and plant fingerprint then come from its ``meta``); any unreadable or invalid content raises DataFileError."""
        header, arrays = npzfile.read(path, FORMAT, FORMAT_VERSION, DataFileError, "data set", check=_check_columns(path))
        try:
            if not isinstance(header["joint_names"], list):
                raise TypeError(f"joint_names must be a list of names, got {header['joint_names']!r}")
            meta = header.get("meta", {})
            if header["format_version"] < 2 and isinstance(meta, dict):
                meta = dict(meta)
                fields = {key: meta.pop(key) for key in _FIELDS_ONCE_IN_META if key in meta}
            else:
                fields = {key: header.get(key) for key in _FIELDS_ONCE_IN_META}
            return cls(dt=header["dt"], joint_names=tuple(header["joint_names"]), meta=meta, **fields,
                       **{k: arrays[k] for k in ("q", "v", "vdot", "tau")})
        except (KeyError, TypeError, ValueError) as exc:
            raise DataFileError(f"{path}: invalid data set ({type(exc).__name__}: {exc})") from exc
