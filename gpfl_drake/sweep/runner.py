"""Run a sweep: skip the finished tasks, train the missing models once, run the rest, summarize.

:func:`run_sweep` is what ``examples/sweep.py`` calls. Its steps:

1. expand the spec into tasks (:func:`~gpfl_drake.sweep.tasks.expand`) and take the lock on
   ``<out>/rows.jsonl`` (:class:`~gpfl_drake.sweep.results.ResultsWriter`);
2. read the rows already there: a task with a row is done (one that raised too, unless
   ``retry_errors``), a torn last line is ignored and its task rerun;
3. train, in this process, the models of the tasks still to run, each once
   (:func:`~gpfl_drake.sweep.models.prepare_models`);
4. run those tasks on the engine and append each row as it arrives;
5. write the summary (:func:`~gpfl_drake.sweep.summary.write_summary`) of every task of the spec.

An engine that fails (a killed worker, a lost cluster) stops the sweep with :class:`SweepStopped`;
Ctrl-C raises KeyboardInterrupt as usual. Either way every row already written stays, and running
the same spec again resumes with the tasks that have none.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from gpfl_drake.progress import bar
from gpfl_drake.sweep.engines import Engine
from gpfl_drake.sweep.models import prepare_models
from gpfl_drake.sweep.results import ResultsWriter, read_rows
from gpfl_drake.sweep.spec import SweepSpec
from gpfl_drake.sweep.summary import write_summary
from gpfl_drake.sweep.tasks import Task, expand, run_task
from gpfl_drake.validation import writable_folder

#: The results file inside a sweep's output folder.
ROWS = "rows.jsonl"


class SweepStopped(RuntimeError):
    """The engine failed before every task had run; the rows written so far are kept."""


@dataclass
class SweepReport:
    """What :func:`run_sweep` did: the spec's tasks, how many were done before and how many ran now,
    the latest row of every task that has one (in task order), damaged lines skipped, the files."""

    spec: SweepSpec
    tasks: list[Task]
    skipped: int
    executed: int
    rows: list[dict]
    damaged: int
    results: Path
    summary: dict | None
    seconds: float

    @property
    def errors(self) -> list[dict]:
        return [r for r in self.rows if r["status"] == "error"]


def run_sweep(spec: SweepSpec, out, cache_dir="cache", engine: Engine = Engine(), progress: bool | None = None,
              retry_errors: bool = False, on_row: Callable[[dict], None] | None = None, summarize: bool = True) -> SweepReport:
    """Run every task of ``spec`` that ``<out>/rows.jsonl`` has no row for (see the module notes).

    ``cache_dir`` holds data sets and models (shared with ``examples/track.py``); ``on_row(row)`` is
    called after each row is written; ``progress``: bars over models and tasks (None: on a terminal).
    """
    start = time.perf_counter()
    out = writable_folder(out, "out")
    cache = writable_folder(cache_dir, "cache")
    tasks = expand(spec)
    path = out / ROWS
    with ResultsWriter(path) as writer:
        previous, _ = read_rows(path)
        todo = [t for t in tasks if t.task_id not in previous or (retry_errors and previous[t.task_id]["status"] == "error")]
        paths = prepare_models(todo, cache, progress)
        threads = engine.threads_per_task()
        items = [(t, paths.get((t.kernel, t.learning)), threads) for t in todo]
        executed = 0
        with bar(len(tasks), f"sweep {spec.name} on {engine.describe()}", progress, unit="task", initial=len(tasks) - len(todo)) as shown:
            try:
                for row in engine.imap_unordered(run_task, items):
                    writer.append(row)
                    executed += 1
                    shown.update(1)
                    shown.set_postfix_str(f"{row['label']}: {row['status']}")
                    if on_row is not None:
                        on_row(row)
            except Exception as exc:
                raise SweepStopped(f"the sweep stopped after {executed} of {len(todo)} tasks ({type(exc).__name__}: {exc}); "
                                   f"the finished rows are in {path}: run it again to resume") from exc
    latest, damaged = read_rows(path)
    rows = [latest[t.task_id] for t in tasks if t.task_id in latest]
    summary = write_summary(rows, out, spec.name, spec.description) if summarize and rows else None
    return SweepReport(spec, tasks, len(tasks) - len(todo), executed, rows, damaged, path, summary, time.perf_counter() - start)
