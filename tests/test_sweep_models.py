"""Tests of gpfl_drake.sweep.models: each model trained once, found again in the cache, loaded once per
process, and the compiled kernels loaded from the disk cache in a new process, not compiled."""

import subprocess
import sys
from pathlib import Path

import pytest

from gpfl_drake.plant import make_controller_plant, plant_fingerprint
from gpfl_drake.sweep import models
from gpfl_drake.sweep.models import kernel_compilations, load_model, model_path, prepare_models
from gpfl_drake.sweep.spec import load_spec, parse_spec
from gpfl_drake.sweep.tasks import expand

TINY = Path(__file__).resolve().parents[1] / "sweeps" / "tiny.toml"

pytestmark = pytest.mark.usefixtures("single_thread_math")  # training on one thread: see helpers.one_thread


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """The tiny models' cache, shared by the sweep tests of this session."""
    return tmp_path_factory.getbasetemp() / "sweep-cache"


def test_each_model_is_trained_once_and_then_found_in_the_cache(cache, monkeypatch):
    trained = []
    real = models.load_or_train
    monkeypatch.setattr(models, "load_or_train", lambda c, k, *a, **kw: trained.append(k) or real(c, k, *a, **kw))
    tasks = expand(load_spec(TINY))
    paths = prepare_models(tasks, cache, progress=False)
    assert sorted(trained) == ["gip", "se"] and len(paths) == 2  # 16 GP tasks, 2 models
    stamps = {p: Path(p).stat().st_mtime_ns for p in paths.values()}
    assert prepare_models(tasks, cache, progress=False) == paths
    assert {p: Path(p).stat().st_mtime_ns for p in paths.values()} == stamps  # reused, not written again
    for (kernel, learning), path in paths.items():
        assert Path(path) == model_path(learning, kernel, cache)


def test_a_lip_task_gets_a_lip_model_trained_with_the_lip_settings(tmp_path):
    spec = parse_spec({"name": "lip", "learning": {"duration": 1.0, "lip_points": 40, "lip_subset": 12, "lip_iterations": 2},
                       "tracking": {"duration": 0.2, "transient": 0.1},
                       "grid": {"controllers": ["GP-FL"], "kernels": ["lip"], "experiments": ["no_error"]}})
    ((kernel, learning), path), = prepare_models(expand(spec), tmp_path, progress=False).items()
    model = load_model(path, plant_fingerprint(make_controller_plant(learning.plant)))
    assert kernel == "lip" and model.kernel_name == "lip" and model.info["num_points"] == 40
    assert (model.info["options"]["subset_size"], model.info["options"]["max_iterations"]) == (12, 2)


def test_a_model_is_loaded_once_per_process_and_again_when_its_file_changes(cache, tmp_path):
    (_, learning), path = next(iter(prepare_models(expand(load_spec(TINY)), cache, progress=False).items()))
    fingerprint = plant_fingerprint(make_controller_plant(learning.plant))
    first = load_model(path, fingerprint)
    assert load_model(path, fingerprint) is first
    copy = tmp_path / "copy.npz"
    copy.write_bytes(Path(path).read_bytes())
    assert load_model(copy, fingerprint) is not first


def test_a_new_process_loads_the_kernels_from_the_disk_cache(cache):
    paths = prepare_models(expand(load_spec(TINY)), cache, progress=False)  # the parent built each evaluator once
    code = ("import sys; from gpfl_drake.gp_model import GPInverseDynamics; from gpfl_drake.sweep.models import kernel_compilations\n"
            "for p in sys.argv[1:]: GPInverseDynamics.load(p).evaluator()\n"
            "print(kernel_compilations())")
    out = subprocess.run([sys.executable, "-c", code, *paths.values()], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "0"


def test_compilations_are_signatures_less_cache_hits(monkeypatch):
    """The count on stand-ins of numba dispatchers: 3 signatures with 1 cache hit and 2 with 2 are 2
    compilations; a module outside the kernel cache's prefix is not counted."""
    import types

    def dispatcher(signatures, hits):
        return types.SimpleNamespace(signatures=signatures, stats=types.SimpleNamespace(cache_hits=hits))

    before = kernel_compilations()
    module = types.ModuleType("gpfl_drake._kernels.standin")
    module.a, module.b = dispatcher(["s1", "s2", "s3"], {"s1": 1}), dispatcher(["s1", "s2"], {"s1": 1, "s2": 1})
    other = types.ModuleType("elsewhere.standin")
    other.c = dispatcher(["s1"], {})
    monkeypatch.setitem(sys.modules, module.__name__, module)
    monkeypatch.setitem(sys.modules, other.__name__, other)
    assert kernel_compilations() == before + 2
