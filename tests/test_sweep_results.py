"""Tests of gpfl_drake.sweep.results: rows appended atomically, torn lines ignored, one writer at a time."""

import fcntl
import os

import pytest

from gpfl_drake.sweep import results
from gpfl_drake.sweep.results import ResultsBusy, ResultsWriter, encode, read_rows


def row(task_id, status="ok", **extra):
    return {"task_id": task_id, "status": status, **extra}


def test_rows_come_back_as_written_and_the_last_row_of_a_task_counts(tmp_path):
    path = tmp_path / "rows.jsonl"
    with ResultsWriter(path) as w:
        w.append(row("a", "error", error={"type": "ValueError", "message": "x"}))
        w.append(row("b", value=1.5))
        w.append(row("a", value=2))
    rows, damaged = read_rows(path)
    assert damaged == 0 and rows == {"a": row("a", value=2), "b": row("b", value=1.5)}
    assert path.read_text().count("\n") == 3


def test_each_row_is_one_write_on_an_append_only_file_then_fsynced(tmp_path, monkeypatch):
    calls = []
    real_write, real_fsync = os.write, os.fsync
    monkeypatch.setattr(results.os, "write", lambda fd, data: calls.append(("write", data)) or real_write(fd, data))
    monkeypatch.setattr(results.os, "fsync", lambda fd: calls.append(("fsync", fd)) or real_fsync(fd))
    with ResultsWriter(tmp_path / "rows.jsonl") as w:
        assert fcntl.fcntl(w._fd, fcntl.F_GETFL) & os.O_APPEND
        calls.clear()
        w.append(row("a", text="x" * 10000))
    assert [c[0] for c in calls] == ["write", "fsync"] and calls[0][1] == encode(row("a", text="x" * 10000))


def test_a_torn_last_line_is_skipped_and_the_next_row_starts_a_line_of_its_own(tmp_path):
    path = tmp_path / "rows.jsonl"
    with ResultsWriter(path) as w:
        w.append(row("a"))
    whole = encode(row("b", value=1))
    with open(path, "ab") as f:  # a writer killed in the middle of its line
        f.write(whole[: len(whole) // 2])
    rows, damaged = read_rows(path)
    assert set(rows) == {"a"} and damaged == 1
    with ResultsWriter(path) as w:
        w.append(row("b", value=1))
    rows, damaged = read_rows(path)
    assert rows == {"a": row("a"), "b": row("b", value=1)} and damaged == 1


def test_lines_that_are_not_rows_are_counted_as_damaged(tmp_path):
    path = tmp_path / "rows.jsonl"
    path.write_text('[1, 2]\n{"task_id": 3, "status": "ok"}\n{"task_id": "x", "status": "maybe"}\n\n' + encode(row("c")).decode())
    rows, damaged = read_rows(path)
    assert set(rows) == {"c"} and damaged == 3
    assert read_rows(tmp_path / "absent.jsonl") == ({}, 0)


def test_non_finite_numbers_are_refused_not_written_as_nan():
    with pytest.raises(ValueError):
        encode(row("a", value=float("nan")))


def test_only_one_sweep_writes_a_file_at_a_time(tmp_path):
    with ResultsWriter(tmp_path / "rows.jsonl"):
        with pytest.raises(ResultsBusy, match="being written by another sweep"):
            ResultsWriter(tmp_path / "rows.jsonl").__enter__()
    with ResultsWriter(tmp_path / "rows.jsonl") as w:  # released at exit
        w.append(row("a"))
