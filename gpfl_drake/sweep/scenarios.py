"""Model-mismatch scenarios: the world a sweep's runs simulate, against the model the controller has.

Only ``"none"`` exists for now: the simulated plant is the one the training data came from. This
module is the seam for the model-mismatch world: a scenario is a name in
:data:`MISMATCH_SCENARIOS` and a branch of :func:`simulated_world`, which turns the nominal
tracking configuration into the one that is simulated; the controller keeps the model (and the
plant fingerprint) of the nominal plant. Nothing else in :mod:`gpfl_drake.sweep` needs to change:
the spec accepts every name listed here, and the scenario's name is part of each task's
configuration, hence of its id.
"""

from __future__ import annotations

from gpfl_drake.experiments import TrackingConfig

#: Scenario names a spec may use.
MISMATCH_SCENARIOS = ("none",)


def simulated_world(scenario: str, nominal: TrackingConfig) -> TrackingConfig:
    """The configuration of the world that is simulated under ``scenario`` (``"none"``: ``nominal``)."""
    if scenario == "none":
        return nominal
    raise ValueError(f"unknown mismatch scenario {scenario!r}; choose from {list(MISMATCH_SCENARIOS)}")
