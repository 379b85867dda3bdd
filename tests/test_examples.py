"""The example scripts end to end, on short settings: they run, print their tables, write the
figures and JSON they promise (the full runs are the README's commands), and keep quiet when asked."""

import importlib.util
import json
import sys
from pathlib import Path

import pytest

from helpers import ARM, TRANSMISSIONS, N, write_arm, write_yaml

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
pytestmark = pytest.mark.usefixtures("single_thread_math")


def load(name):
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


QUICK = ["--data-duration", "1", "--subset", "40", "--iterations", "3", "--no-cache"]


def test_track_runs_every_controller_and_writes_its_outputs(tmp_path, capsys):
    out = tmp_path / "track"
    assert load("track").main(["--duration", "0.05", "--kernels", "gip", "--out", str(out), *QUICK]) == 0
    printed = capsys.readouterr().out
    assert "Results (failure" in printed and "GP-FL-DCE (GIP)" in printed and "Diagnostics" in printed
    report = json.loads((out / "metrics.json").read_text())
    for experiment in ("no_error", "initial_error"):
        assert set(report["metrics"][experiment]) == {"exact FL", "GP-FL (GIP)", "GP-FL-DCE (GIP)", "FF-PD (GIP)"}
        assert set(report["diagnostics"][experiment]) == {"GP-FL (GIP)", "GP-FL-DCE (GIP)", "FF-PD (GIP)"}
        for kind in ("joints", "torques", "errors"):
            assert (out / f"{experiment}_{kind}.png").stat().st_size > 10_000
    assert (out / "paper_initial_error_error.png").is_file()
    assert report["config"]["duration"] == 0.05 and len(report["config"]["frequencies"]) == N


def test_learn_scores_every_kernel_and_writes_its_outputs(tmp_path, capsys):
    out = tmp_path / "learn"
    lip = ["--lip-points", "40", "--lip-subset", "12", "--lip-iterations", "2"]
    assert load("learn").main(["--out", str(out), "--kernels", "se", "gip", "lip", *lip, *QUICK]) == 0
    printed = capsys.readouterr().out
    assert "| SE (ours) |" in printed and "| GIP (paper) |" in printed and "| LIP (ours) |" in printed
    assert "LIP (paper)" not in printed  # the paper has no LIP
    report = json.loads((out / "nmse.json").read_text())
    assert set(report["models"]) == {"se", "gip", "lip"} and "paper_nmse_percent" not in report["models"]["lip"]
    assert all(len(m["nmse_percent"]) == N for m in report["models"].values())
    assert (out / "abs_errors_boxplot.png").stat().st_size > 10_000


@pytest.mark.parametrize("script, argv, message", [
    ("track", ["--omega", "-1"], "omega must be > 0"),
    ("track", ["--omega", "1e-300"], "omega 1e-300 and zeta 2 give Kp = ω² = 0"),
    ("track", ["--omega", "1e5"], "TrackingConfig.omega 100000 rad/s is more than the 0.001 s loop realises"),
    ("track", ["--omega", "150", "--zeta", "5"], "the largest ω is 99.02 rad/s"),
    ("track", ["--duration", "nan"], "duration must be finite"),
    ("learn", ["--subset", "-5"], "subset_size must be >= 2"),
    ("learn", ["--noise", "-1"], "torque_noise_std must be >= 0"),
    ("track", ["--amplitude-measure", "rms"], "--amplitude-measure: invalid choice: 'rms'"),
    ("track", ["--limit-margin", "-0.1"], "--limit-margin -0.1: "),
    ("track", ["--limit-margin", "1.0"], "within limit_margin 1.0 of a joint limit"),
    ("learn", ["--train-amplitude", "0"], "--train-amplitude 0.0: "),
    ("learn", ["--noise-rule", "cv"], "--noise-rule: invalid choice: 'cv'"),
    ("fidelity", ["--noise-rules", "--peer-data", "/nonexistent"], "--peer-data /nonexistent: peer data: no file"),
])
def test_bad_options_are_usage_errors_before_any_work(script, argv, message, capsys):
    with pytest.raises(SystemExit) as exit_:
        load(script).main(argv + ["--no-cache"])
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["--payload-sweep", "--masses", "-1", "nan"], "--masses -1: payload mass must be >= 0, got -1.0"),
    (["--payload-sweep", "--masses", "3.5", "nan"], "--masses nan: payload mass must be finite, got nan"),
    (["--payload-sweep", "--masses", "3.5", "1e6"], "--masses 1e+06: Payload.mass 1e+06 kg is more than 42 kg"),
    (["--payload-sweep", "--masses", "3.5", "3.5"], "--masses names 3.5 kg more than once"),
    (["--horizon", "1e9"], "--horizon 1e+09: TrackingConfig.duration 1e+09 s needs about"),
    (["--horizon", "60"], "--horizon 60: the reference leaves the joint limits"),
    (["--omegas", "10", "100", "1e5"], "TrackingConfig.omega 100000 rad/s is more than the 0.001 s loop realises"),
    (["--payload", "1e300"], "Payload.mass 1e+300 kg is more than 42 kg"),
    (["--friction-scale", "1e300"], "JointFriction.coulomb on joint 1 is 3.1909e+299 N·m, more than 320 N·m"),
])
def test_mismatch_refuses_bad_options_before_any_work_and_writes_nothing(argv, message, tmp_path, capsys):
    """Each used to fail after the study had run (a traceback from payload_sweep or run_tracking)
    or to run on a robot that means nothing; now a usage error (exit code 2) before the study
    starts, and --out is not even created."""
    module = load("mismatch")

    def no_work(*args, **kwargs):
        raise AssertionError("the study started before the options were checked")

    module.run_mismatch_study = module.payload_sweep = module.run_ablation = module.run_targets = no_work
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exit_:
        module.main([*argv, "--out", str(out), "--quiet"])
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("argv, message", [
    (["--n-max", "4999"], "EpisodeConfig.n_max = 4999 is below the first episode's samples"),
    (["--episodes", "0"], "EpisodeConfig.episodes"),
    (["--eval-seeds", "0", "1500"], "EpisodeConfig.eval_seeds [1500] are training references' seeds"),
    (["--scenarios", "default", "moon"], "--scenarios: no scenario 'moon'"),
    (["--robot", "panda"], "an iiwa 14 scenario"),
])
def test_episodes_refuses_bad_options_before_any_work_and_writes_nothing(argv, message, tmp_path, capsys):
    """A budget below one episode, no episode, an evaluation seed among the training references, a
    scenario that does not exist, a robot the scenarios do not fit: exit code 2, naming it, before
    any run; neither --out nor --cache is created."""
    module = load("episodes")

    def no_work(*args, **kwargs):
        raise AssertionError("the loop started before the options were checked")

    module.run_episodes = no_work
    out, cache = tmp_path / "out", tmp_path / "cache"
    with pytest.raises(SystemExit) as exit_:
        module.main([*argv, "--out", str(out), "--cache", str(cache), "--quiet"])
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err
    assert not out.exists() and not cache.exists()


#: ``--robot`` values that are refused, each with what the message must name (``{dir}``: the test's folder).
BAD_ROBOTS = {
    "unknown name": ("ur5", {}, "unknown robot 'ur5'"),
    "floating base": ("arm.yaml", {"joint1": "floating", "transmissions": TRANSMISSIONS.split("\n")[1]}, "floating base"),
    "other joint type": ("arm.yaml", {"joint1": "planar", "transmissions": TRANSMISSIONS.split("\n")[1]},
                         "joint 'joint1' is of type 'planar'"),
    "missing base frame": ("arm.yaml", {"base_frame": "base"}, "base_frame 'base' is not a frame of the model"),
    "q0 of the wrong length": ("arm.yaml", {"q0": [0.0, 0.0, 0.0]}, "q0 has 3 entries, the model has 2 joints"),
    "no such file": ("missing.yaml", None, "missing.yaml"),
}


@pytest.mark.parametrize("script", ["track", "learn", "mismatch"])
@pytest.mark.parametrize("case", list(BAD_ROBOTS))
def test_a_robot_that_does_not_fit_is_a_usage_error_and_nothing_is_written(script, case, tmp_path, capsys):
    """A bad ``--robot`` (a floating base, a joint that is not revolute or prismatic, a base frame
    the model lacks, a q0 of the wrong size, no such robot) exits with code 2 naming the field or
    file, before any work: neither --out nor --cache is created."""
    robot, change, message = BAD_ROBOTS[case]
    if robot.endswith(".yaml") and change is not None:
        fields = {k: v for k, v in change.items() if k in ARM}
        write_arm(tmp_path, **{k: v for k, v in change.items() if k not in ARM})
        robot = str(write_yaml(tmp_path / robot, {**ARM, **fields}))
    elif robot.endswith(".yaml"):
        robot = str(tmp_path / robot)
    out, cache = tmp_path / "out", tmp_path / "cache"
    with pytest.raises(SystemExit) as exit_:
        load(script).main(["--robot", robot, "--out", str(out), "--cache", str(cache), "--quiet"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "--robot" in err and message in err, err
    assert not out.exists() and not cache.exists()


@pytest.mark.parametrize("script", ["track", "learn"])
def test_bad_output_and_cache_paths_are_usage_errors_before_any_work(script, tmp_path, capsys, monkeypatch):
    """``--out`` naming a file or a folder that cannot be written, and such a ``--cache``, are found
    before the work starts (nothing is collected or trained), as usage errors naming the option."""
    import gpfl_drake.collection

    def no_work(*args, **kwargs):
        raise AssertionError("work started before the paths were checked")

    monkeypatch.setattr(gpfl_drake.collection, "collect_dataset", no_work)
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    for argv, message in ((["--out", str(a_file)], "--out"), (["--out", str(a_file / "sub")], "--out"),
                          (["--cache", str(a_file)], "--cache")):
        with pytest.raises(SystemExit) as exit_:
            load(script).main(argv + ["--quiet"])
        assert exit_.value.code == 2
        err = capsys.readouterr().err
        assert message in err and str(a_file) in err


@pytest.mark.parametrize("script, argv", [
    ("track", ["--exact-only", "--duration", "0.05"]),
    ("learn", QUICK),
], ids=["track", "learn"])
def test_quiet_prints_no_progress_even_on_a_terminal(script, argv, tmp_path, capsys, monkeypatch):
    """With --quiet nothing reaches stderr, though stderr says it is a terminal (where bars and
    status lines are shown by default: the same run without --quiet writes there)."""
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    assert load(script).main([*argv, "--out", str(tmp_path / "quiet"), "--quiet"]) == 0
    quiet = capsys.readouterr()
    assert quiet.err == "", quiet.err
    assert quiet.out  # the tables are still printed
    assert load(script).main([*argv, "--out", str(tmp_path / "loud")]) == 0
    assert capsys.readouterr().err


class _Stop(Exception):
    pass


@pytest.mark.parametrize("script, work", [("track", "load_or_collect"), ("learn", "run_learning")])
def test_learning_defaults_come_from_learning_config(script, work, tmp_path, monkeypatch):
    """The scripts hold no defaults of their own for the data and training settings: with other
    LearningConfig defaults, the configuration that reaches the work is LearningConfig()'s."""
    from dataclasses import dataclass

    from gpfl_drake.app import learning

    @dataclass(frozen=True)
    class Other(learning.LearningConfig):
        amplitude: float = 0.45
        amplitude_measure: str = "std"
        limit_margin: float = 0.15
        subset_size: int = 33

    monkeypatch.setattr(learning, "LearningConfig", Other)
    module = load(script)
    seen = []

    def stop(config, *args, **kwargs):
        seen.append(config)
        raise _Stop

    monkeypatch.setattr(module, work, stop)
    with pytest.raises(_Stop):
        module.main(["--out", str(tmp_path / "out"), "--no-cache", "--quiet"])
    assert seen == [Other()]


def test_learn_coverage_prints_the_data_protocol_rule_without_training(capsys, monkeypatch):
    from gpfl_drake.app.learning import LearningConfig

    module = load("learn")

    def no_work(*args, **kwargs):
        raise AssertionError("--coverage collected or trained")

    monkeypatch.setattr(module, "run_learning", no_work)
    assert module.main(["--coverage", "--no-cache"]) == 0
    printed = capsys.readouterr().out
    assert "reference seeds 0, 1, 2, 3" in printed and "**no**" not in printed  # the default covers every joint
    assert f"| 1 | {LearningConfig().amplitude:g} |" in printed  # the rule's answer for the default training seed is the default
