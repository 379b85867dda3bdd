"""Tests of gpfl_drake.paper.lip_study on a tiny case (200 points per set, a few iterations): its
rows are the library's models scored against Drake, LIP's inertia matrix is symmetric, the models
are cached, and the report files are written."""

import json

import numpy as np
import pytest

from gpfl_drake.app.learning import LearningConfig, load_or_collect
from gpfl_drake.gp_model import GPInverseDynamics
from gpfl_drake.metrics import nmse_percent
from gpfl_drake.paper import lip_study
from gpfl_drake.experiments import TrackingConfig
from gpfl_drake.paper.lip_study import LIPStudy, run_lip_study, run_lip_tracking, tracking_markdown, write_lip_report
from helpers import assert_png

pytestmark = pytest.mark.usefixtures("single_thread_math")

TINY_DATA = LearningConfig(duration=2.0, subset_size=30, max_iterations=3, selection_size=0)
TINY = LIPStudy(sizes=(40,), lip_subset=15, lip_iterations=3, states=5)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """One cache for the module's tests: the tiny data sets and models are made once."""
    return tmp_path_factory.mktemp("lip_study_cache")


def test_the_study_scores_lip_and_gip_against_drake_and_caches_its_models(cache, tmp_path, monkeypatch):
    result = run_lip_study(TINY, cache, progress=False, config=TINY_DATA)
    rows = {r["kernel"]: r for r in result["rows"]}
    assert set(rows) == {"gip", "lip"} and all(r["size"] == 40 and r["states"] == 5 for r in rows.values())
    assert rows["lip"]["inertia_asymmetry_max"] == 0.0  # from the kinetic energy: symmetric by construction
    # a row's nMSE is its cached model's on the test set
    test = load_or_collect(TINY_DATA, "test", cache, progress=False)
    files = sorted((cache / "lip_study").glob("model-lip-40-*.npz"))
    assert len(files) == 1
    model = GPInverseDynamics.load(files[0])
    np.testing.assert_allclose(rows["lip"]["nmse"], nmse_percent(model.predict(test.q, test.v, test.vdot), test.tau), rtol=1e-9)
    # a second run trains nothing
    monkeypatch.setattr(lip_study, "train_inverse_dynamics", lambda *a, **k: (_ for _ in ()).throw(AssertionError("retrained")))
    again = run_lip_study(TINY, cache, progress=False, config=TINY_DATA)
    assert [r["nmse"] for r in again["rows"]] == [r["nmse"] for r in result["rows"]]
    paths = write_lip_report(tmp_path / "out", result)
    assert json.loads(paths[0].read_text())["rows"] == result["rows"]
    assert "| 40 | LIP |" in paths[1].read_text()
    assert_png(paths[2])


def test_the_tracking_runs_lip_and_gip_controllers_beside_exact_fl(cache, tmp_path):
    result = run_lip_tracking(TINY, (0,), cache, progress=False, config=TINY_DATA, base=TrackingConfig(duration=1.1))
    labels = {(r["label"], r["experiment"]) for r in result["rows"]}
    assert labels == {(c, e) for c in ("exact FL", "GP-FL (LIP)", "GP-FL-DCE (LIP)", "GP-FL (GIP)", "GP-FL-DCE (GIP)")
                      for e in ("no_error", "initial_error")}
    exact = [r for r in result["rows"] if r["label"] == "exact FL"]
    assert all(not r["failed"] and r["max_error_after_deg"] < 1.0 for r in exact)
    table = tracking_markdown(result)
    assert table.splitlines()[0].startswith("| N | controller | no_error:") and "| 40 | GP-FL-DCE (LIP) |" in table
    paths = write_lip_report(tmp_path / "out", tracking=result)
    assert [p.name for p in paths] == ["lip_tracking.json", "lip_tracking.md"]


def test_bad_study_settings_are_refused_by_name(cache):
    with pytest.raises(ValueError, match="LIPStudy.sizes"):
        LIPStudy(sizes=())
    with pytest.raises(ValueError, match="LIPStudy.lip_subset"):
        LIPStudy(lip_subset=1)
    with pytest.raises(ValueError, match=r"sizes \[9999\] exceed the 200 training samples"):
        run_lip_study(LIPStudy(sizes=(9999,)), cache, progress=False, config=TINY_DATA)
