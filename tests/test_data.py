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


# -- fuzzing ----------------------------------------------------------------------------------------
# Files made from a valid data-set file by structural edits (header fields to other types, values,
# huge numbers, NaN, deep nesting; arrays to other shapes and dtypes, 0-size, object, float16,
# big-endian, strings; members that declare huge sizes or hold no array) and by damaged bytes either
# load as a consistent data set or raise DataFileError naming the file: within a deadline and a
# memory bound, and never unpickling anything. More examples: $GPFL_DRAKE_FUZZ_EXAMPLES.
import os  # noqa: E402
from unittest import mock  # noqa: E402

from hypothesis import example, given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from gpfl_drake.data import FORMAT, JOINT_TYPES  # noqa: E402
from helpers import MemoryProbe, Outcomes, apply_bytes, build_npz, byte_operations, fuzz_settings, npz_operations  # noqa: E402

#: The cap on a fuzzed file's declared arrays [bytes] ($GPFL_DRAKE_MAX_FILE_BYTES for the fuzz test),
#: small so that the memory bound below is tight.
FUZZ_CAP = 4 * 2**20
#: Peak memory one load may add: the arrays as read (at most the cap), one float64 copy of them (at
#: most the cap again, the columns being float64) and 4 MiB for the header's JSON objects (from the
#: at most 600 kB of text the fuzzer writes) and the interpreter's and numpy's own buffers.
FUZZ_MEMORY = 2 * FUZZ_CAP + 4 * 2**20


def _fuzz_bases(folder):
    """The header of a valid file of each format (2: written by ``save``; 1: the same with the joint
    types and fingerprint in ``meta``) and its arrays: 12 samples of 3 joints, one prismatic."""
    rng = np.random.default_rng(3)
    q, v, vdot, tau = (rng.normal(size=(12, 3)) for _ in range(4))
    ds = InverseDynamicsDataset(q, v, vdot, tau, 0.01, ("shoulder", "elbow", "slide"), joint_types=("revolute", "revolute", "prismatic"),
                                plant_fingerprint=FINGERPRINT, meta={"seed": 3, "options": {"duration": 0.12, "amplitudes": [0.3, 0.6]}})
    arrays = npz_arrays(ds.save(folder / "valid.npz"))
    current = json.loads(str(arrays.pop("header")))
    assert current["format"] == FORMAT
    first = {k: v for k, v in current.items() if k not in ("joint_types", "plant_fingerprint")}
    first.update(format_version=1, meta=dict(current["meta"], joint_types=current["joint_types"], plant_fingerprint=FINGERPRINT))
    return {1: first, 2: current}, arrays


def _check_dataset(ds: InverseDynamicsDataset, folder) -> None:
    """What a loaded data set promises: four finite float64 columns of one shape [N, n], N ≥ 1, one
    distinct name (and type, if known) per joint, a positive finite dt, JSON-able meta; saved again,
    it loads back the same."""
    N, n = len(ds), ds.num_joints
    assert N >= 1 and len(ds.joint_names) == n == len(set(ds.joint_names)) and all(isinstance(s, str) for s in ds.joint_names)
    for k in ("q", "v", "vdot", "tau"):
        a = getattr(ds, k)
        assert a.dtype == np.float64 and a.shape == (N, n) and a.flags.c_contiguous and np.all(np.isfinite(a)), k
    assert ds.X.shape == (N, 3 * n)
    assert isinstance(ds.dt, float) and np.isfinite(ds.dt) and ds.dt > 0
    assert ds.joint_types is None or (len(ds.joint_types) == n and set(ds.joint_types) <= set(JOINT_TYPES))
    assert ds.plant_fingerprint is None or (isinstance(ds.plant_fingerprint, str) and ds.plant_fingerprint)
    json.dumps(ds.meta, allow_nan=False)
    back = InverseDynamicsDataset.load(ds.save(folder / "again.npz"))
    assert all(np.array_equal(getattr(back, k), getattr(ds, k)) for k in ("q", "v", "vdot", "tau"))
    assert (back.dt, back.joint_names, back.joint_types, back.plant_fingerprint, back.meta) == \
           (ds.dt, ds.joint_names, ds.joint_types, ds.plant_fingerprint, ds.meta)


def test_fuzzed_dataset_files_load_consistently_or_raise_data_file_error(tmp_path):
    headers, arrays = _fuzz_bases(tmp_path)
    marker, path, probe = tmp_path / "unpickled", tmp_path / "fuzzed.npz", MemoryProbe()
    outcomes = Outcomes("data-set files")
    # damaged bytes mostly end at the zip layer (its CRCs and directory): a third of the examples have them
    cases = st.sampled_from(sorted(headers)).flatmap(
        lambda version: st.tuples(st.just(version), npz_operations(headers[version], arrays), st.booleans(), byte_operations(keep=14)))

    @fuzz_settings(120)
    @given(case=cases)
    @example(case=(2, [("array", "q", (2**19, 3), "<f2", "zeros", 0)], True, ("keep",)))  # float16: 4x its bytes as float64
    def run(case):
        version, ops, compress, damage = case
        path.write_bytes(apply_bytes(build_npz(headers[version], arrays, ops, marker, compress), damage))
        outcome = []

        def load():
            try:
                outcome.append(InverseDynamicsDataset.load(path))
            except DataFileError as exc:  # the loader's own error; anything else fails the test
                outcome.append(exc)

        growth = probe.growth(load)
        assert not marker.exists(), "loading the file unpickled an object array"
        assert growth < FUZZ_MEMORY, f"loading grew the peak memory by {growth / 2**20:.0f} MiB"
        outcomes.add(outcome[0], path)
        if isinstance(outcome[0], DataFileError):
            assert str(path) in str(outcome[0])
        else:
            _check_dataset(outcome[0], tmp_path)

    with mock.patch.dict(os.environ, {npzfile.ENV_MAX_BYTES: str(FUZZ_CAP)}):
        for version in headers:  # the valid files load (and everything the loader imports is loaded)
            path.write_bytes(build_npz(headers[version], arrays, [], marker))
            _check_dataset(InverseDynamicsDataset.load(path), tmp_path)
        run()
    outcomes.report()


def test_sample_draws_distinct_samples_in_their_order_and_all_when_asked_for_more():
    rng = np.random.default_rng(3)
    q = np.arange(40.0)[:, None] * np.ones((1, 2))
    data = InverseDynamicsDataset(q, rng.normal(size=(40, 2)), rng.normal(size=(40, 2)), rng.normal(size=(40, 2)), 0.01, ("a", "b"))
    drawn = data.sample(10, seed=5)
    rows = drawn.q[:, 0].astype(int)
    assert len(set(rows)) == 10 and np.all(np.diff(rows) > 0)  # distinct rows, in time order
    np.testing.assert_array_equal(rows, np.sort(np.random.default_rng(5).choice(40, 10, replace=False)))
    np.testing.assert_array_equal(drawn.tau, data.tau[rows])
    assert data.sample(40, seed=5) is data and data.sample(99, seed=5) is data
