"""Tests of gpfl_drake.sweep.results: rows appended atomically, torn lines ignored, one writer at a time,
rows that cannot be summarized read as errors, and the file opened only if it is a regular file."""

import fcntl
import json
import os
import threading

import pytest

from gpfl_drake.sweep import results
from gpfl_drake.sweep.results import INVALID, ResultsBusy, ResultsPathError, ResultsWriter, check_results_path, encode, read_rows

METRICS = {"failed": False, "failure_time": None, "worst_max_error_after_deg": 0.1, "failure_bound": 0.25}


def row(task_id, status="ok", **extra):
    """A row that can be summarized: ok with metrics, or an error with its type and message."""
    body = {"metrics": dict(METRICS), "error": None} if status == "ok" else {"metrics": None, "error": {"type": "ValueError", "message": "x"}}
    return {"task_id": task_id, "status": status, "label": "exact FL", "config": {"experiment": "no_error"}, **body, **extra}


def test_rows_come_back_as_written_and_the_last_row_of_a_task_counts(tmp_path):
    path = tmp_path / "rows.jsonl"
    with ResultsWriter(path) as w:
        w.append(row("a", "error"))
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


@pytest.mark.parametrize("change, named", [
    ({"metrics": None}, "status 'ok' with metrics None, not a table"),
    ({"metrics": [1, 2]}, "not a table"),
    ({"metrics": {**METRICS, "failed": "no"}}, "metrics.failed 'no' is not true or false"),
    ({"metrics": {**METRICS, "failed": True}}, "metrics.failure_time None is not a finite time >= 0 of a failed run"),
    ({"metrics": {**METRICS, "worst_max_error_after_deg": None}}, "metrics.worst_max_error_after_deg None is not a number"),
    ({"metrics": {**METRICS, "worst_max_error_after_deg": float("nan")}}, "metrics.worst_max_error_after_deg nan"),
    ({"metrics": {**METRICS, "worst_max_error_after_deg": -1.0}}, "is not a number >= 0"),
    ({"metrics": {**METRICS, "failure_bound": float("inf")}}, "metrics.failure_bound inf is not a finite number > 0"),
    ({"label": None}, "label None is not a string"),
    ({"config": None}, "config None is not a table"),
    ({"status": "error", "error": None}, "status 'error' with error None"),
])
def test_a_row_that_cannot_be_summarized_is_read_as_an_error(tmp_path, change, named):
    path = tmp_path / "rows.jsonl"
    bad = {**row("a"), **change}
    path.write_bytes(json.dumps(bad).encode() + b"\n" + encode(row("b")))  # json.dumps writes NaN and Infinity as they come
    rows, damaged = read_rows(path)
    assert damaged == 0 and rows["b"] == row("b")
    assert rows["a"]["status"] == "error" and rows["a"]["metrics"] is None and rows["a"]["error"]["type"] == INVALID
    assert named in rows["a"]["error"]["message"]


def test_an_infinite_steady_state_error_is_a_value_not_a_damaged_row(tmp_path):
    path = tmp_path / "rows.jsonl"
    path.write_text('{"task_id": "a", "status": "ok", "label": "GP-FL (SE)", "config": {}, "metrics": {"failed": false, '
                    '"failure_time": null, "worst_max_error_after_deg": Infinity, "failure_bound": 0.25}}\n')
    rows, damaged = read_rows(path)
    assert damaged == 0 and rows["a"]["status"] == "ok" and rows["a"]["metrics"]["worst_max_error_after_deg"] == float("inf")


def test_a_rows_file_that_is_a_symbolic_link_is_refused_and_its_target_untouched(tmp_path):
    target = tmp_path / "elsewhere.txt"
    target.write_text("keep\n")
    link = tmp_path / "rows.jsonl"
    link.symlink_to(target)
    for attempt in (lambda: ResultsWriter(link).__enter__(), lambda: read_rows(link), lambda: check_results_path(link)):
        with pytest.raises(ResultsPathError, match="rows.jsonl is a symbolic link, not a regular file"):
            attempt()
    assert target.read_text() == "keep\n"
    dangling = tmp_path / "dangling" / "rows.jsonl"
    dangling.parent.mkdir()
    dangling.symlink_to(tmp_path / "created-through-the-link")
    with pytest.raises(ResultsPathError, match="symbolic link"):
        ResultsWriter(dangling).__enter__()
    assert not (tmp_path / "created-through-the-link").exists()


def test_a_rows_file_that_is_a_fifo_or_a_folder_is_refused_without_hanging(tmp_path):
    fifo = tmp_path / "rows.jsonl"
    os.mkfifo(fifo)
    outcome = []

    def attempt():
        for call in (lambda: ResultsWriter(fifo).__enter__(), lambda: read_rows(fifo)):
            try:
                call()
                outcome.append("opened")
            except ResultsPathError as exc:
                outcome.append(str(exc))

    worker = threading.Thread(target=attempt, daemon=True)
    worker.start()
    worker.join(10)
    if worker.is_alive():  # blocked in open(): a reader and a writer let it return, so that the test ends
        os.close(os.open(fifo, os.O_RDONLY | os.O_NONBLOCK))
        with open(fifo, "wb"):
            pass
        worker.join(10)
    assert not worker.is_alive() and len(outcome) == 2 and all("rows.jsonl is a FIFO, not a regular file" in o for o in outcome)
    with pytest.raises(ResultsPathError, match="is a FIFO"):
        check_results_path(fifo)
    folder = tmp_path / "folder" / "rows.jsonl"
    folder.mkdir(parents=True)
    with pytest.raises(ResultsPathError, match="rows.jsonl is a folder, not a regular file"):
        ResultsWriter(folder).__enter__()
    check_results_path(tmp_path / "absent.jsonl")  # a file not there yet is fine
