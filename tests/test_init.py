"""Tests of gpfl_drake's public API: every listed name resolves to its module's object, an unknown
name is an AttributeError, and the numerical core imports without pydrake."""

import importlib
import subprocess
import sys

import pytest

import gpfl_drake


@pytest.mark.parametrize("name", sorted(gpfl_drake._PUBLIC))
def test_every_public_name_is_its_modules_object(name):
    assert getattr(gpfl_drake, name) is getattr(importlib.import_module(gpfl_drake._PUBLIC[name]), name)
    assert name in dir(gpfl_drake)


def test_an_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'train'"):
        gpfl_drake.train  # noqa: B018


def test_the_numerical_core_imports_without_pydrake():
    code = ("import sys, gpfl_drake, gpfl_drake.kernels, gpfl_drake.gp, gpfl_drake.gp_model, gpfl_drake.dynamics, gpfl_drake.laws;"
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'pydrake'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]"
