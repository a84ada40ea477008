"""The scenarios armait plans, one module each, looked up by name in one registry (:mod:`armait.scenarios.registry`).

- :mod:`armait.scenarios.data_collection`: Case 2, routes to ground IoT devices (``armait/UavDataCollection-v0``);
- :mod:`armait.scenarios.mec`: Case 1, UAVs as edge computing servers (``armait/UavMec-v0``), with its two training
  cases (``mec``, the move choice, and ``mec-continuous``, the paper's actions).

Each module registers its scenario when it is imported; a scenario outside the package registers itself the same way
(docs/extending.md).
"""

from armait.scenarios import data_collection, mec
from armait.scenarios.registry import (
    LEARNED,
    TRAINING_CASES,
    Scenario,
    TrainingCase,
    get_scenario,
    register_scenario,
    scenario_names,
    scenario_of,
)

__all__ = [
    "LEARNED",
    "TRAINING_CASES",
    "Scenario",
    "TrainingCase",
    "data_collection",
    "get_scenario",
    "mec",
    "register_scenario",
    "scenario_names",
    "scenario_of",
]
