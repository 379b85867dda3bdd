"""Run a sweep: skip the finished tasks, train the missing models once, run the rest, summarize.

:func:`run_sweep` is what ``examples/sweep.py`` calls. Its steps:

1. check the spec's size (:func:`~gpfl_drake.sweep.spec.check_size`) and that the engine's
   backend is installed (:meth:`~gpfl_drake.sweep.engines.Engine.check_available`), expand the
   spec into tasks (:func:`~gpfl_drake.sweep.tasks.expand`) and take the lock on
   ``<out>/rows.jsonl`` (:class:`~gpfl_drake.sweep.results.ResultsWriter`);
2. read the rows already there: a task with a row is done (one that raised too, unless
   ``retry_errors``), a torn last line is ignored and its task rerun; a row that cannot be
   summarized (metrics that do not parse, another task's configuration) counts as an error
   (:data:`~gpfl_drake.sweep.results.INVALID`); damaged lines and such rows are logged;
3. train, in this process, the models of the tasks still to run, each once
   (:func:`~gpfl_drake.sweep.models.prepare_models`);
4. run those tasks on the engine and append each row as it arrives;
5. write the summary (:func:`~gpfl_drake.sweep.summary.write_summary`) of every task of the spec.

An engine that fails (a killed worker, a lost cluster), or a row that cannot be written (a full
disk), stops the sweep with :class:`SweepStopped`; Ctrl-C raises KeyboardInterrupt as usual. Either
way every row already written stays, and running the same spec again resumes with the tasks that
have none.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from gpfl_drake.progress import bar
from gpfl_drake.sweep.engines import Engine
from gpfl_drake.sweep.models import prepare_models
from gpfl_drake.sweep.results import INVALID, ResultsWriter, as_invalid
from gpfl_drake.sweep.spec import MAX_TASKS, SweepSpec, check_size
from gpfl_drake.sweep.summary import write_summary
from gpfl_drake.sweep.tasks import Task, expand, run_task
from gpfl_drake.validation import writable_folder

#: The results file inside a sweep's output folder.
ROWS = "rows.jsonl"

log = logging.getLogger(__name__)


class SweepStopped(RuntimeError):
    """The engine failed, or a row could not be written, before every task had run; the rows written so far are kept."""


@dataclass
class SweepReport:
    """What :func:`run_sweep` did: the spec's tasks, how many were done before and how many ran now,
    the latest row of every task that has one (in task order), damaged lines skipped, the files,
    and how many of the rows could not be summarized (counted among the errors)."""

    spec: SweepSpec
    tasks: list[Task]
    skipped: int
    executed: int
    rows: list[dict]
    damaged: int
    results: Path
    summary: dict | None
    seconds: float
    invalid: int = 0

    @property
    def errors(self) -> list[dict]:
        return [r for r in self.rows if r["status"] == "error"]


def _spec_rows(latest: dict, tasks: list[Task]) -> list[dict]:
    """The latest row of each task that has one, in task order; a row whose configuration or label
    is not its task's (a damaged or foreign row under the task's id) as an invalid error row."""
    rows = []
    for task in tasks:
        row = latest.get(task.task_id)
        if row is None:
            continue
        if row["config"] != task.config() or row["label"] != task.label:
            row = as_invalid(row, f"its config or label is not that of task {task.task_id}", config=task.config(), label=task.label)
        rows.append(row)
    return rows


def _invalid(rows: list[dict]) -> int:
    return sum(r["status"] == "error" and r["error"]["type"] == INVALID for r in rows)


def _log_damage(path, damaged: int, invalid: int) -> None:
    if damaged:
        log.warning("%s: %d damaged line%s skipped (not rows: a task they were for counts as not done)", path, damaged,
                    "s" if damaged > 1 else "")
    if invalid:
        log.warning("%s: %d row%s that cannot be summarized (metrics that do not parse, or another task's configuration) "
                    "counted as errors; retry the errors to run them again", path, invalid, "s" if invalid > 1 else "")


def run_sweep(spec: SweepSpec, out, cache_dir="cache", engine: Engine = Engine(), progress: bool | None = None,
              retry_errors: bool = False, on_row: Callable[[dict], None] | None = None, summarize: bool = True,
              max_tasks: int | None = MAX_TASKS) -> SweepReport:
    """Run every task of ``spec`` that ``<out>/rows.jsonl`` has no row for (see the module notes).

    ``cache_dir`` holds data sets and models (shared with ``examples/track.py``); ``on_row(row)`` is
    called after each row is written; ``progress``: bars over models and tasks (None: on a terminal);
    ``max_tasks``: the most tasks the spec may have (None: no limit; :func:`~gpfl_drake.sweep.spec.check_size`).
    """
    start = time.perf_counter()
    check_size(spec, max_tasks, f"spec {spec.name}")
    engine.check_available()
    out = writable_folder(out, "out")
    cache = writable_folder(cache_dir, "cache")
    tasks = expand(spec)
    path = out / ROWS
    with ResultsWriter(path) as writer:
        previous, damaged = writer.rows()
        previous_rows = _spec_rows(previous, tasks)
        _log_damage(path, damaged, _invalid(previous_rows))
        errors = {r["task_id"] for r in previous_rows if r["status"] == "error"}
        todo = [t for t in tasks if t.task_id not in previous or (retry_errors and t.task_id in errors)]
        paths = prepare_models(todo, cache, progress)
        threads = engine.threads_per_task()
        items = [(t, paths.get((t.kernel, t.learning)), threads) for t in todo]
        executed = 0
        with bar(len(tasks), f"sweep {spec.name} on {engine.describe()}", progress, unit="task", initial=len(tasks) - len(todo)) as shown:
            results = engine.imap_unordered(run_task, items)
            try:
                while True:
                    try:
                        row = next(results)
                    except StopIteration:
                        break
                    except Exception as exc:
                        raise SweepStopped(f"the sweep stopped after {executed} of {len(todo)} tasks ({type(exc).__name__}: {exc}); "
                                           f"the finished rows are in {path}: run it again to resume") from exc
                    try:
                        writer.append(row)
                    except OSError as exc:
                        raise SweepStopped(f"the sweep stopped after {executed} of {len(todo)} tasks: a row could not be written to "
                                           f"{path} ({exc.strerror or exc}); the finished rows are kept there: make room and run "
                                           "it again to resume") from exc
                    executed += 1
                    shown.update(1)
                    shown.set_postfix_str(f"{row['label']}: {row['status']}")
                    if on_row is not None:
                        on_row(row)
            finally:
                results.close()
        latest, damaged = writer.rows()
    rows = _spec_rows(latest, tasks)
    summary = write_summary(rows, out, spec.name, spec.description) if summarize and rows else None
    return SweepReport(spec, tasks, len(tasks) - len(todo), executed, rows, damaged, path, summary, time.perf_counter() - start,
                       _invalid(rows))
