"""Tests of gpfl_drake.data: central differences, the InverseDynamicsDataset and its files (round
trip, every kind of bad file, bad content, bad metadata), its typed joint types and plant
fingerprint (checked, saved, and read from the metadata of files of the first format)."""

import dataclasses
import json

import numpy as np
import pytest

from gpfl_drake import npzfile
from gpfl_drake.data import DataFileError, InverseDynamicsDataset, central_difference
from helpers import BAD_FILES, N, load_bad_file, newer_version, npz_arrays

FINGERPRINT = "0123456789abcdef" * 4


def test_central_difference_exact_on_quadratic():
    dt = 0.25  # a power of two: t, t², and the difference quotient are exact in binary
    t = np.arange(12) * dt
    v = np.stack([t**2, 3 * t**2 + t, -t**2 + 7.0], axis=1)
    d = central_difference(v, dt)
    assert d.shape == (10, 3)
    tc = t[1:-1]
    assert np.array_equal(d, np.stack([2 * tc, 6 * tc + 1, -2 * tc], axis=1))


def test_central_difference_second_order_accuracy():
    """Error of (v(t+h) - v(t-h)) / 2h on sin is h²/6 · cos'''; halving h divides it by 4."""
    errs = []
    for dt in (1e-2, 5e-3):
        t = np.arange(0, 2.0, dt)
        d = central_difference(np.sin(t)[:, None], dt)[:, 0]
        errs.append(np.max(np.abs(d - np.cos(t[1:-1]))))
        assert errs[-1] <= dt**2 / 6 * (1 + 1e-3)
    assert 3.8 < errs[0] / errs[1] < 4.2


# -- data-set files ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def dataset_file(tiny_dataset, tmp_path_factory):
    ds = dataclasses.replace(tiny_dataset, joint_types=("revolute",) * (N - 1) + ("prismatic",), plant_fingerprint=FINGERPRINT)
    return ds, ds.save(tmp_path_factory.mktemp("data") / "data.npz")


def test_dataset_round_trip(dataset_file):
    ds, path = dataset_file
    back = InverseDynamicsDataset.load(path)
    for k in ("q", "v", "vdot", "tau"):
        assert np.array_equal(getattr(back, k), getattr(ds, k))
    assert back.dt == ds.dt and back.joint_names == ds.joint_names and back.meta == ds.meta
    assert back.joint_types == ("revolute",) * (N - 1) + ("prismatic",) and back.plant_fingerprint == FINGERPRINT
    assert np.array_equal(back.X, np.hstack([ds.q, ds.v, ds.vdot]))
    part = back.subset(slice(0, 10))
    assert len(part) == 10 and (part.joint_types, part.plant_fingerprint) == (back.joint_types, FINGERPRINT)


def test_a_file_of_the_first_format_with_its_fields_in_meta_loads(dataset_file, tmp_path):
    """Format 1 kept the joint types and the fingerprint in ``meta``: they are read from there."""
    ds, path = dataset_file
    arrays = npz_arrays(path)
    header = json.loads(str(arrays.pop("header")))
    meta = dict(header.pop("meta"), joint_types=header.pop("joint_types"), plant_fingerprint=header.pop("plant_fingerprint"))
    old = tmp_path / "format1.npz"
    npzfile.write(old, dict(header, format_version=1, meta=meta), arrays)
    back = InverseDynamicsDataset.load(old)
    assert back.joint_types == ds.joint_types and back.plant_fingerprint == FINGERPRINT and back.meta == ds.meta
    without = tmp_path / "format1_bare.npz"  # a format-1 file that recorded neither
    npzfile.write(without, dict(header, format_version=1, meta=ds.meta), arrays)
    assert (InverseDynamicsDataset.load(without).joint_types, InverseDynamicsDataset.load(without).plant_fingerprint) == (None, None)
    bad = tmp_path / "format1_bad.npz"
    npzfile.write(bad, dict(header, format_version=1, meta=dict(meta, joint_types=["revolute"] * (N - 1) + ["hinge"])), arrays)
    with pytest.raises(DataFileError, match="joint_types must name one of"):
        InverseDynamicsDataset.load(bad)


def test_a_current_file_with_the_fields_in_meta_is_refused(dataset_file, tmp_path):
    _, path = dataset_file
    arrays = npz_arrays(path)
    header = json.loads(str(arrays.pop("header")))
    bad = tmp_path / "meta.npz"
    npzfile.write(bad, dict(header, meta=dict(header["meta"], plant_fingerprint=FINGERPRINT)), arrays)
    with pytest.raises(DataFileError, match=r"meta\['plant_fingerprint'\] is not metadata but a field"):
        InverseDynamicsDataset.load(bad)


def test_typed_fields_are_checked():
    a = np.zeros((3, 2))
    ds = InverseDynamicsDataset(a, a, a, a, 0.01, ("a", "b"), joint_types=["prismatic", "revolute"], plant_fingerprint=FINGERPRINT)
    assert ds.joint_types == ("prismatic", "revolute")  # stored as a tuple
    assert InverseDynamicsDataset(a, a, a, a, 0.01, ("a", "b")).joint_types is None
    for types, message in ((("revolute",), "1 joint types for 2 joints"), (("revolute", "hinge"), "joint_types must name one of"),
                           ("revolute", "joint_types must name one of"), (("revolute", 1), "joint_types must name one of")):
        with pytest.raises(ValueError, match=message):
            InverseDynamicsDataset(a, a, a, a, 0.01, ("a", "b"), joint_types=types)
    for fingerprint in ("", 12, b"ab"):
        with pytest.raises(TypeError, match="plant_fingerprint must be a non-empty str"):
            InverseDynamicsDataset(a, a, a, a, 0.01, ("a", "b"), plant_fingerprint=fingerprint)
    for key in ("joint_types", "plant_fingerprint"):
        with pytest.raises(ValueError, match=f"meta\\['{key}'\\] is not metadata but a field of the data set: pass {key}="):
            InverseDynamicsDataset(a, a, a, a, 0.01, ("a", "b"), meta={key: "x"})


@pytest.mark.parametrize("make_bad", BAD_FILES, ids=[f.__name__ for f in BAD_FILES])
def test_bad_dataset_files_raise_data_file_error(dataset_file, make_bad, tmp_path):
    bad, message = load_bad_file(dataset_file[1], make_bad, tmp_path, InverseDynamicsDataset.load, DataFileError)
    assert str(bad) in message
    if make_bad is newer_version:
        assert "999" in message and "newer" in message


@pytest.mark.parametrize("case", ["no_dt", "short_q", "nan_tau"])
def test_dataset_file_with_bad_content_raises_data_file_error(dataset_file, tmp_path, case):
    _, path = dataset_file
    arrays = npz_arrays(path)
    if case == "no_dt":
        header = json.loads(str(arrays["header"]))
        del header["dt"]
        arrays["header"] = np.array(json.dumps(header))
    elif case == "short_q":
        arrays["q"] = arrays["q"][:-1]
    else:
        arrays["tau"] = arrays["tau"].copy()
        arrays["tau"][3, 0] = np.nan
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(DataFileError):
        InverseDynamicsDataset.load(tmp_path / "bad.npz")


def test_dataset_validation():
    q = np.zeros((5, 2))
    InverseDynamicsDataset(q, q, q, q, 0.01, ("a", "b"))  # valid
    bad_nan = q.copy()
    bad_nan[2, 1] = np.nan
    with pytest.raises(ValueError, match="vdot"):
        InverseDynamicsDataset(q, q, bad_nan, q, 0.01, ("a", "b"))
    with pytest.raises(ValueError, match="tau"):
        InverseDynamicsDataset(q, q, q, np.full((5, 2), np.inf), 0.01, ("a", "b"))
    with pytest.raises(ValueError, match="share one shape"):
        InverseDynamicsDataset(q, q, q, np.zeros((4, 2)), 0.01, ("a", "b"))
    with pytest.raises(ValueError, match="share one shape"):
        InverseDynamicsDataset(q, np.zeros((5, 3)), q, q, 0.01, ("a", "b"))
    with pytest.raises(ValueError, match="share one shape"):
        InverseDynamicsDataset(np.zeros(5), np.zeros(5), np.zeros(5), np.zeros(5), 0.01, ("a",))
    with pytest.raises(ValueError, match="joint names"):
        InverseDynamicsDataset(q, q, q, q, 0.01, ("a", "b", "c"))


def test_model_file_is_not_a_dataset(tiny_model, tmp_path):
    with pytest.raises(DataFileError, match="not a gpfl_drake data set"):
        InverseDynamicsDataset.load(tiny_model.save(tmp_path / "model.npz"))


def test_missing_dataset_file_raises_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        InverseDynamicsDataset.load(tmp_path / "nope.npz")


def test_dataset_refuses_bad_metadata_and_names():
    a = np.zeros((3, 2))
    with pytest.raises(TypeError, match="joint_names must be a sequence of str"):
        InverseDynamicsDataset(a, a, a, a, 0.01, "ab")
    with pytest.raises(ValueError, match="distinct"):
        InverseDynamicsDataset(a, a, a, a, 0.01, ("j", "j"))
    with pytest.raises(ValueError, match="dt"):
        InverseDynamicsDataset(a, a, a, a, True, ("a", "b"))
    with pytest.raises(ValueError, match="no samples"):
        InverseDynamicsDataset(a[:0], a[:0], a[:0], a[:0], 0.01, ("a", "b"))
    with pytest.raises(ValueError, match="JSON"):
        InverseDynamicsDataset(a, a, a, a, 0.01, ("a", "b"), meta={"x": object()})
    with pytest.raises(TypeError, match="meta must be a dict"):
        InverseDynamicsDataset(a, a, a, a, 0.01, ("a", "b"), meta=[1])
    with pytest.raises(TypeError, match="complex"):
        InverseDynamicsDataset(a + 0j, a, a, a, 0.01, ("a", "b"))
    assert InverseDynamicsDataset(a, a, a, a, np.float32(0.01), ("a", "b")).dt == pytest.approx(0.01)
