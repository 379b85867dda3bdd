"""Model-mismatch scenarios: the world a sweep's runs simulate, against the model the controller has.

A scenario is a name in :data:`MISMATCH_SCENARIOS`; :func:`scenario_world` gives the world factory
(:mod:`gpfl_drake.world`) that :func:`~gpfl_drake.experiments.run_tracking` simulates, while the
controller keeps the model and the plant fingerprint of the nominal plant. ``"none"``: the nominal
robot the training data came from; ``"default"`` and ``"held_out"``: the mismatch study's two
scenarios (:data:`gpfl_drake.mismatch.options.SCENARIOS`, docs/mismatch.md). Nothing else in
:mod:`gpfl_drake.sweep` needs to change: the spec accepts every name listed here, and the
scenario's name is part of each task's configuration, hence of its id and of the summaries' settings.
"""

from __future__ import annotations

from gpfl_drake.mismatch.options import SCENARIOS
from gpfl_drake.mismatch.world import TrueWorld
from gpfl_drake.world import NominalWorld, WorldFactory

#: Scenario names a spec may use.
MISMATCH_SCENARIOS = ("none", *SCENARIOS)


def scenario_world(scenario: str) -> WorldFactory:
    """The world simulated under ``scenario``: :class:`~gpfl_drake.world.NominalWorld` for ``"none"``,
    else the scenario's :class:`~gpfl_drake.mismatch.world.TrueWorld`."""
    if scenario == "none":
        return NominalWorld()
    if scenario in SCENARIOS:
        return TrueWorld(SCENARIOS[scenario]())
    raise ValueError(f"unknown mismatch scenario {scenario!r}; choose from {list(MISMATCH_SCENARIOS)}")
