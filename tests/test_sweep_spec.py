"""Tests of gpfl_drake.sweep.spec: the spec files load, and a bad spec is refused by name before any work."""

import copy
try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib
from pathlib import Path

import pytest

from gpfl_drake.app.learning import LearningConfig
from gpfl_drake.sweep.spec import AXES, CONTROLLERS, Grid, SpecError, load_spec, parse_spec

SWEEPS = Path(__file__).resolve().parents[1] / "sweeps"
TINY = tomllib.loads((SWEEPS / "tiny.toml").read_text())


def with_(path: str, value):
    """The tiny spec's data with ``path`` (dotted) set to ``value`` (``...``: removed)."""
    data = copy.deepcopy(TINY)
    *tables, key = path.split(".")
    where = data
    for t in tables:
        where = where.setdefault(t, {})
    if value is ...:
        where.pop(key)
    else:
        where[key] = value
    return data


def test_the_tiny_spec_loads_with_its_settings():
    spec = load_spec(SWEEPS / "tiny.toml")
    assert spec.name == "tiny" and len(spec.grids) == 1
    assert spec.grids[0].reference_seeds == (0, 1) and spec.grids[0].controllers == ("exact FL", "GP-FL", "GP-FL-DCE")
    assert spec.learning.duration == 2.0 and spec.learning.subset_size == 50 and spec.learning.max_iterations == 5
    assert spec.tracking.duration == 0.3 and spec.transient == 0.1
    assert spec.grids[0].omegas == AXES["omegas"][1]  # left out: the default


@pytest.mark.parametrize("path", sorted(SWEEPS.glob("*.toml")), ids=lambda p: p.name)
def test_every_spec_file_of_the_project_loads(path):
    assert load_spec(path).grids


def test_a_scalar_axis_is_one_value_and_a_list_of_grids_is_their_union():
    data = with_("grid.reference_seeds", 3)
    assert parse_spec(data).grids[0].reference_seeds == (3,)
    data["grid"] = [dict(TINY["grid"]), {"controllers": ["exact FL"], "reference_seeds": [5]}]
    spec = parse_spec(data)
    assert len(spec.grids) == 2 and spec.grids[1] == Grid(controllers=("exact FL",), reference_seeds=(5,))


@pytest.mark.parametrize("path, value, named", [
    ("colour", "blue", "unknown key 'colour'"),
    ("grids", [], "write [[grid]]"),
    ("grid.seeds", [0], "unknown key grid.'seeds'"),
    ("learning.train_seed", 3, "unknown key learning.'train_seed'"),
    ("tracking.omega", 50.0, "unknown key tracking.'omega'"),
    ("plant.gravity", 9.81, "gravity"),
    ("grid.controllers", ["GP-FL", "LQR"], "grid.controllers[1]: unknown 'LQR'"),
    ("grid.kernels", ["matern"], "grid.kernels[0]: unknown 'matern'"),
    ("grid.experiments", ["no_error", "big_error"], "grid.experiments[1]"),
    ("grid.mismatch", ["heavier_payload"], "grid.mismatch[0]: unknown 'heavier_payload'"),
    ("grid.reference_seeds", [], "grid.reference_seeds is empty"),
    ("grid", [], "grid is empty"),
    ("grid", ..., "no [grid]"),
    ("grid.reference_seeds", [0, 0], "grid.reference_seeds repeats 0"),
    ("grid.reference_seeds", ["3"], "grid.reference_seeds[0] must be an integer"),
    ("grid.reference_seeds", [1.5], "grid.reference_seeds[0] must be an integer"),
    ("grid.train_seeds", [True], "grid.train_seeds[0] must be an integer"),
    ("grid.reference_seeds", [-1], "grid.reference_seeds[0] must be >= 0"),
    ("grid.amplitudes", ["0.3"], "grid.amplitudes[0] must be a number"),
    ("grid.amplitudes", [0.0], "grid.amplitudes[0] must be > 0"),
    ("grid.omegas", [-10.0], "grid.omegas[0] must be > 0"),
    ("grid.controllers", [1], "grid.controllers[0] must be a name"),
    ("learning.subset_size", 0.5, "learning.subset_size must be an integer"),
    ("learning.friction", "yes", "learning.friction must be True or False"),
    ("tracking.duration", "long", "tracking.duration must be a number"),
    ("tracking.transient", 0.5, "tracking.transient 0.5 s leaves no steady state"),
    ("learning", 3, "learning must be a table"),
    ("name", 7, "name must be a string"),
])
def test_a_bad_spec_is_refused_by_name(path, value, named):
    with pytest.raises(SpecError) as info:
        parse_spec(with_(path, value), source="bad.toml")
    assert named in str(info.value) and str(info.value).startswith("bad.toml: ")


def test_the_library_configurations_refuse_values_through_the_spec():
    data = with_("tracking.duration", 0.0005)
    with pytest.raises(SpecError, match="bad.toml: TrackingConfig.duration 0.0005 s is shorter than one plant step"):
        parse_spec(data, source="bad.toml")


def test_refusal_comes_before_any_work(monkeypatch):
    """Parsing a spec collects and trains nothing: a bad one fails without touching the pipeline."""
    called = []
    monkeypatch.setattr(LearningConfig, "data_key", lambda *a: called.append(a))
    with pytest.raises(SpecError):
        parse_spec(with_("grid.kernels", ["matern"]))
    assert not called


def test_unreadable_files_are_refused_by_name(tmp_path):
    with pytest.raises(SpecError, match="no such spec file"):
        load_spec(tmp_path / "missing.toml")
    (tmp_path / "broken.toml").write_text("[grid\n")
    with pytest.raises(SpecError, match="broken.toml: not a readable TOML file"):
        load_spec(tmp_path / "broken.toml")


def test_every_controller_of_the_study_can_be_swept():
    assert CONTROLLERS == ("exact FL", "GP-FL", "GP-FL-DCE", "FF-PD")
