"""Model-mismatch scenarios: the robot a sweep's runs simulate, against the model the controller has.

A scenario is a name in :data:`MISMATCH_SCENARIOS` and a branch of :func:`true_robot`, which returns
the :class:`~gpfl_drake.mismatch.TrueRobot` that :func:`~gpfl_drake.experiments.run_tracking`
simulates (its ``robot=``); the controller keeps the model and the plant fingerprint of the
nominal plant. ``"none"``: the nominal iiwa the training data came from; ``"default"`` and
``"held_out"``: the mismatch study's two scenarios (:data:`gpfl_drake.mismatch.options.SCENARIOS`,
docs/mismatch.md). Nothing else in :mod:`gpfl_drake.sweep` needs to change: the spec accepts every
name listed here, and the scenario's name is part of each task's configuration, hence of its id
and of the summaries' settings.
"""

from __future__ import annotations

from gpfl_drake.mismatch.options import SCENARIOS

#: Scenario names a spec may use.
MISMATCH_SCENARIOS = ("none", *SCENARIOS)


def true_robot(scenario: str):
    """The robot simulated under ``scenario``: a ``TrueRobot``, or None for the nominal iiwa (``"none"``)."""
    if scenario == "none":
        return None
    if scenario in SCENARIOS:
        return SCENARIOS[scenario]()
    raise ValueError(f"unknown mismatch scenario {scenario!r}; choose from {list(MISMATCH_SCENARIOS)}")
