"""The house, read from the code's imports: every module of gpfl_drake in one layer, no import from a
lower layer to a higher one, none hidden inside a function, the numerical core free of pydrake, and
the studies siblings (docs/architecture.md)."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "gpfl_drake"

#: Layer of each module, lowest first (a package name stands for all of its modules).
LAYERS = {
    "core": ["validation", "npzfile", "progress", "plotting", "kernels", "gp", "data", "dynamics", "laws", "trajectories",
             "metrics", "coverage", "novelty", "residual", "lip", "lip_model", "model_file", "gp_model", "fastpath", "lcm_log", "logs"],
    "edge": ["plant", "robot", "world", "systems", "supervisor", "collection", "experiments", "lcm", "iiwa_log"],
    "app": ["app"],
    "studies": ["paper", "mismatch"],
    "sweep": ["sweep"],
}
RANK = {layer: k for k, layer in enumerate(LAYERS)}
#: Studies that stand side by side: neither imports the other.
SIBLINGS = ("paper", "mismatch")


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        yield ".".join(parts[:-1] if parts[-1] == "__init__" else parts), path


def _unit(module: str) -> str:
    """``gpfl_drake.fastpath._sekernel`` → ``fastpath``; ``gpfl_drake.plant`` → ``plant``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _layer(module: str) -> str:
    unit = _unit(module)
    for layer, units in LAYERS.items():
        if unit in units:
            return layer
    raise AssertionError(f"module {module} is in no layer of tests/test_layers.py: place it in LAYERS")


def _imports(module: str, path: Path):
    """``(imported module, line, inside a function)`` for every import of ``path``."""
    tree = ast.parse(path.read_text(), str(path))
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    functions = [node for node in ast.walk(tree) if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))]
    nested = {id(inner) for f in functions for inner in ast.walk(f) if inner is not f}
    nested |= {id(f) for f in functions}
    for node in ast.walk(tree):
        inside = id(node) in nested
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno, inside
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            yield target, node.lineno, inside
            for alias in node.names:  # ``from gpfl_drake import npzfile`` imports the module npzfile
                if target == "gpfl_drake" and ((PACKAGE / f"{alias.name}.py").is_file() or (PACKAGE / alias.name).is_dir()):
                    yield f"gpfl_drake.{alias.name}", node.lineno, inside


MODULES = [m for m in _modules() if m[0] != "gpfl_drake"]  # the package's __init__ is the curated public API


def test_every_module_is_placed_in_a_layer():
    for module, _ in MODULES:
        _layer(module)


@pytest.mark.parametrize("module,path", MODULES, ids=[m for m, _ in MODULES])
def test_imports_go_down_the_house(module, path):
    layer = _layer(module)
    for target, line, inside in _imports(module, path):
        if not target.startswith("gpfl_drake.") and target != "gpfl_drake":
            if layer == "core":
                assert not target.startswith("pydrake"), f"{path}:{line}: the numerical core imports {target}"
            continue
        if target == "gpfl_drake":
            continue
        assert not inside, f"{path}:{line}: gpfl_drake import of {target} hidden inside a function"
        assert RANK[_layer(target)] <= RANK[layer], f"{path}:{line}: {layer} module {module} imports {_layer(target)} module {target}"
        unit, other = _unit(module), _unit(target)
        assert not (unit in SIBLINGS and other in SIBLINGS and unit != other), f"{path}:{line}: study {unit} imports study {other}"


def test_the_check_sees_a_violation(tmp_path):
    """The reader itself: a core module importing the edge inside a function is reported as such."""
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from gpfl_drake.plant import add_robot\n    from . import world\n")
    found = list(_imports("gpfl_drake.kernels", bad))
    assert found == [("gpfl_drake.plant", 2, True), ("gpfl_drake", 3, True), ("gpfl_drake.world", 3, True)]
    assert RANK[_layer(found[0][0])] > RANK[_layer("gpfl_drake.kernels")]
