"""Tests of gpfl_drake.sweep.engines: results as they finish on joblib's process workers, waves where a
backend cannot hand them out one by one, a killed worker stops the engine. The Dask and Ray engines
run whole sweeps in test_sweep_runner.py."""

import math
import os
import time

import joblib
import pytest

from gpfl_drake.sweep.engines import Engine, as_finished


def slow_square(x, delay):
    time.sleep(delay)
    return x * x


def die_on(x, bad):
    if x == bad:
        os._exit(3)  # a worker killed in the middle of its task
    time.sleep(0.2)
    return x


@pytest.mark.parametrize("kwargs, named", [
    ({"backend": "spark"}, "unknown backend 'spark'"),
    ({"workers": 0}, "workers must be >= 1"),
    ({"workers": 1.5}, "workers must be an integer"),
    ({"scheduler": "tcp://127.0.0.1:8786"}, "a scheduler address is for the dask or ray backend"),
])
def test_bad_engines_are_refused_by_name(kwargs, named):
    with pytest.raises((TypeError, ValueError), match=named):
        Engine(**kwargs)


def test_threads_share_the_cores_among_local_workers():
    assert Engine(workers=1).threads_per_task() == max(1, os.cpu_count())
    assert Engine(workers=64).threads_per_task() == 1
    assert Engine("dask", scheduler="tcp://127.0.0.1:1").threads_per_task() == 1


def test_one_worker_runs_in_this_process():
    assert list(Engine().imap_unordered(os.getpid, [(), ()])) == [os.getpid()] * 2
    assert list(Engine().imap_unordered(math.sqrt, [])) == []


def test_process_workers_hand_out_results_as_they_finish():
    items = [(1, 1.5), (2, 0.0), (3, 0.0), (4, 0.0)]
    got = list(Engine(workers=2).imap_unordered(slow_square, items))
    assert sorted(got) == [1, 4, 9, 16] and got[-1] == 1  # the slow first task arrives last


def test_a_backend_without_generators_runs_in_waves():
    with joblib.parallel_config(backend="multiprocessing", n_jobs=2):  # joblib's own: no return_as="generator"
        assert sorted(as_finished(slow_square, [(x, 0.0) for x in range(7)], 2)) == [x * x for x in range(7)]


def test_a_killed_worker_stops_the_engine_after_the_finished_results():
    got = []
    with pytest.raises(Exception, match="(?i)terminated|killed|exit"):
        for x in Engine(workers=2).imap_unordered(die_on, [(x, 5) for x in range(8)]):
            got.append(x)
    assert 5 not in got
