"""Tests of gpfl_drake.npzfile, one per guarantee of its module notes: loading never runs code from
the file, declared sizes are capped before anything is decompressed, writes are atomic (also with
concurrent writers), stale temporaries are cleaned, and what is not a regular file is named."""

import io
import json
import os
import threading
import time
import zipfile

import numpy as np
import pytest

from gpfl_drake import npzfile

FMT = "gpfl_drake.test"
HEADER = {"format": FMT, "format_version": 1}


class FileError(ValueError):
    """The ``error`` type handed to npzfile.read here."""


def read(path, **kwargs):
    return npzfile.read(path, FMT, 1, FileError, "test file", **kwargs)


def test_round_trip(tmp_path):
    arrays = {"x": np.arange(6.0).reshape(2, 3), "names": np.array(["a", "b"])}
    path = npzfile.write(tmp_path / "sub" / "f.npz", dict(HEADER, note="kept"), arrays)
    header, back = read(path)
    assert header["note"] == "kept" and set(back) == set(arrays)
    for k, a in arrays.items():
        np.testing.assert_array_equal(back[k], a)


class Planted:
    """Unpickling this creates ``marker``: what a pickled array in a file could do."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_an_array_of_python_objects_is_refused_and_never_unpickled(tmp_path):
    marker = tmp_path / "code-ran"
    path = tmp_path / "objects.npz"
    np.savez(path, header=np.array(json.dumps(HEADER)), x=np.array([Planted(str(marker))], dtype=object))
    with pytest.raises(FileError, match="Python objects") as err:
        read(path)
    assert str(path) in str(err.value) and "allow_pickle" not in str(err.value)
    assert not marker.exists()


def npy_header_only(shape, dtype="<f8") -> bytes:
    """A ``.npy`` member that declares ``shape`` but holds no data."""
    out = io.BytesIO()
    np.lib.format.write_array_header_1_0(out, {"descr": dtype, "fortran_order": False, "shape": shape})
    return out.getvalue()


def test_declared_sizes_are_capped_before_decompressing(tmp_path):
    path = tmp_path / "bomb.npz"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("header.npy", npy_header_only((), "<U64"))
        z.writestr("x.npy", npy_header_only((10**6, 10**4)))  # declares 74.5 GiB in a file of a few hundred bytes
    assert path.stat().st_size < 1000
    with pytest.raises(FileError, match="more than the cap") as err:
        read(path)
    assert "x.npy" in str(err.value) and npzfile.ENV_MAX_BYTES in str(err.value)


def test_the_cap_can_be_set_by_environment_or_argument(tmp_path, monkeypatch):
    path = npzfile.write(tmp_path / "f.npz", HEADER, {"x": np.zeros(1000)})  # 8000 bytes of data
    read(path)  # under the default cap
    with pytest.raises(FileError, match="more than the cap"):
        read(path, max_bytes_=4000)
    monkeypatch.setenv(npzfile.ENV_MAX_BYTES, "4000")
    assert npzfile.max_bytes() == 4000
    with pytest.raises(FileError, match="more than the cap"):
        read(path)
    read(path, max_bytes_=10**6)  # the argument wins
    for bad in ("lots", "0", "-5"):
        monkeypatch.setenv(npzfile.ENV_MAX_BYTES, bad)
        with pytest.raises(ValueError, match=npzfile.ENV_MAX_BYTES):
            npzfile.max_bytes()


class Unsaveable:
    """An 'array' whose conversion fails halfway through a write."""

    def __array__(self, *args, **kwargs):
        raise RuntimeError("disk full, say")


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = npzfile.write(tmp_path / "f.npz", HEADER, {"x": np.ones(3)})
    before = path.read_bytes()
    with pytest.raises(RuntimeError, match="disk full"):
        npzfile.write(path, HEADER, {"x": np.zeros(3), "y": Unsaveable()})
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.npz"]


def test_concurrent_writers_each_publish_a_complete_file(tmp_path):
    """Readers running beside four writers of one file only ever see a complete file of one writer."""
    path = npzfile.write(tmp_path / "f.npz", dict(HEADER, writer=-1), {"x": np.full(20_000, -1.0)})
    errors, seen = [], set()
    done = threading.Event()

    def writer(k):
        try:
            for _ in range(5):
                npzfile.write(path, dict(HEADER, writer=k), {"x": np.full(20_000, float(k))})
        except BaseException as exc:
            errors.append(exc)

    def reader():
        try:
            while not done.is_set():
                header, arrays = read(path)
                assert np.all(arrays["x"] == header["writer"]), "a file mixing two writers"
                seen.add(header["writer"])
        except BaseException as exc:
            errors.append(exc)

    readers = [threading.Thread(target=reader) for _ in range(2)]
    writers = [threading.Thread(target=writer, args=(k,)) for k in range(4)]
    for t in readers + writers:
        t.start()
    for t in writers:
        t.join()
    done.set()
    for t in readers:
        t.join()
    assert not errors, errors
    assert read(path)[0]["writer"] in range(4) and seen
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.npz"]  # no temporary left


def test_stale_temporaries_are_removed_by_the_next_writer_and_never_read(tmp_path):
    path = npzfile.write(tmp_path / "f.npz", HEADER, {"x": np.ones(2)})
    stale, fresh = tmp_path / ".f.npz.dead.tmp", tmp_path / ".f.npz.busy.tmp"
    for tmp in (stale, fresh):
        tmp.write_bytes(b"half a file")
    old = time.time() - npzfile.STALE_SECONDS - 60
    os.utime(stale, (old, old))
    np.testing.assert_array_equal(read(path)[1]["x"], np.ones(2))  # the temporaries are not read
    npzfile.write(path, HEADER, {"x": np.zeros(2)})
    assert not stale.exists() and fresh.exists()  # another writer's may still be in progress


def test_what_is_not_a_regular_file_is_named(tmp_path):
    folder = tmp_path / "folder.npz"
    folder.mkdir()
    with pytest.raises(FileError, match="is a folder"):
        read(folder)
    fifo = tmp_path / "pipe.npz"
    os.mkfifo(fifo)
    with pytest.raises(FileError, match="FIFO"):
        read(fifo)  # refused from its kind, without opening it (which would block)
    with pytest.raises(FileNotFoundError, match="test file not found"):
        read(tmp_path / "nope.npz")


def test_an_empty_array_counts_every_declared_dimension(tmp_path):
    """An array of shape (0, k) holds nothing but tells a reader "k": it counts as k entries, so
    a huge k is refused before anything is read; an empty array of modest shape still loads."""
    path = tmp_path / "empty.npz"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("header.npy", npy_header_only((), "<U64"))
        z.writestr("x.npy", npy_header_only((0, 2**40)))
    with pytest.raises(FileError, match="more than the cap") as err:
        read(path)
    assert "x.npy" in str(err.value) and "(0, 1099511627776)" in str(err.value) and "empty array" in str(err.value)
    fine = npzfile.write(tmp_path / "fine.npz", HEADER, {"x": np.zeros((0, 7))})
    assert read(fine)[1]["x"].shape == (0, 7)


def test_a_header_is_capped_on_its_own(tmp_path):
    path = tmp_path / "big_header.npz"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("header.npy", npy_header_only((), f"<U{5 * 2**20}"))  # 20 MiB of characters declared
    with pytest.raises(FileError, match="header of 20.0 MiB"):
        read(path)


def test_check_sees_the_declared_shapes_before_any_array_is_read(tmp_path):
    """``check`` gets the header and the declared shapes and dtypes; what it raises refuses the file,
    also one whose array data is missing (so nothing of the array was read before it)."""
    seen = []

    def check(header, declared):
        seen.append((header, declared))
        if declared["x"][0][0] > 2:
            raise FileError("x has too many rows")

    path = npzfile.write(tmp_path / "f.npz", HEADER, {"x": np.zeros((2, 3), dtype=np.float32), "n": np.arange(4, dtype=np.int64)})
    read(path, check=check)
    assert seen == [(HEADER, {"x": ((2, 3), np.dtype(np.float32)), "n": ((4,), np.dtype(np.int64))})]
    hollow = tmp_path / "hollow.npz"
    with zipfile.ZipFile(hollow, "w") as z:
        out = io.BytesIO()
        np.save(out, np.array(json.dumps(HEADER)))
        z.writestr("header.npy", out.getvalue())
        z.writestr("x.npy", npy_header_only((5, 3)))  # declared, no data
    with pytest.raises(FileError, match="x has too many rows"):
        read(hollow, check=check)


def test_a_write_gives_the_umasks_mode_without_touching_the_process_umask(tmp_path, monkeypatch):
    """The file gets mode 0644 less the umask, applied by the system: the umask, shared by every
    thread of the process, is never changed (a thread creating a file meanwhile would get mode 0666)."""
    def no_umask(mask):
        raise AssertionError(f"os.umask({mask:o}) called by a write")

    previous = os.umask(0o027)
    monkeypatch.setattr(os, "umask", no_umask)
    try:
        path = npzfile.write(tmp_path / "f.npz", HEADER, {"x": np.ones(2)})
    finally:
        monkeypatch.undo()
        os.umask(previous)
    assert os.stat(path).st_mode & 0o777 == 0o640
    np.testing.assert_array_equal(read(path)[1]["x"], np.ones(2))
