"""The scenarios a mission can be, as the mission reader and the planner see them: one :class:`MissionScenario` per
scenario, keyed by its name (RL4CO keys its registries by ``env.name``).

rag knows the two case studies of the paper and nothing of the application: ``armait.scenarios`` bundles each
scenario's env, planners and report with the :class:`MissionScenario` registered here, and a new scenario registers
its own with :func:`register_mission_scenario` (docs/extending.md). The knowledge base still needs the scenario's
card (a ``kind: scenario`` rule) before the planner can design for it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass


@dataclass(frozen=True)
class MissionScenario:
    """What the mission reader and the planner know of one scenario.

    :param name: the scenario's name, as specs and scenario cards spell it (``"data_collection"``).
    :param cue: a regular expression of the words that name the scenario in a mission (matched on the lower-cased
        text; the scenario with the most matches wins, and a tie is asked about).
    :param description: one sentence of what the scenario is, matched by meaning when no cue is found.
    :param node_noun: the plural noun of the scenario's nodes in a mission (``"IoT devices"``).
    :param task: the task clause of the rewritten query, with ``{nodes}`` for the node count.
    :param search_words: how the planner's searches name the scenario (``"IoT data collection"``).
    """

    name: str
    cue: str
    description: str
    node_noun: str
    task: str
    search_words: str

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[a-z][a-z0-9_]*", self.name):
            raise ValueError(f"a scenario name is lower-case letters, digits and '_', got {self.name!r}")
        try:
            re.compile(self.cue)
        except re.error as error:
            raise ValueError(f"scenario {self.name!r}: cue is no regular expression ({error})") from error
        if "{nodes}" not in self.task:
            raise ValueError(f"scenario {self.name!r}: task must hold '{{nodes}}', got {self.task!r}")


_REGISTRY: dict[str, MissionScenario] = {}


def register_mission_scenario(scenario: MissionScenario) -> MissionScenario:
    """Add ``scenario`` to the scenarios a mission can be; registering the same one again changes nothing.

    :param scenario: the scenario.
    :return: ``scenario``.
    :raises ValueError: when another scenario of that name is registered.
    """
    known = _REGISTRY.setdefault(scenario.name, scenario)
    if known != scenario:
        raise ValueError(f"scenario {scenario.name!r} is registered already, with other words")
    return scenario


def scenario_names() -> tuple[str, ...]:
    """The registered scenarios' names, in the order they were registered."""
    return tuple(_REGISTRY)


def mission_scenarios() -> tuple[MissionScenario, ...]:
    """The registered scenarios, in the order they were registered."""
    return tuple(_REGISTRY.values())


def mission_scenario(name: str) -> MissionScenario:
    """The registered scenario ``name``.

    :raises ValueError: naming the scenario and the registered ones.
    """
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(f"scenario must be one of {list(_REGISTRY)}, got {name!r}") from None


#: Case 2 of the paper: UAVs charge ground IoT devices and collect their data.
DATA_COLLECTION = register_mission_scenario(
    MissionScenario(
        name="data_collection",
        cue=r"\b(?:collect\w*\s+(?:the\s+|their\s+|sensor\s+|iot\s+)?data|data\s+collection|gather\w*\s+"
        r"(?:the\s+)?data|data\s+gathering|harvest\w*\s+data|read\w*\s+(?:the\s+)?sensors|iot|iotds?|wireless\s+"
        r"power|wpt|wireless(?:ly)?\s+charg\w*|sensors?|sensor\s+nodes?|smart\s+meters?)\b",
        description="UAVs fly to ground IoT sensors, charge them wirelessly and collect their data",
        node_noun="IoT devices",
        task="for efficient data collection from {nodes} IoT devices",
        search_words="IoT data collection",
    )
)
#: Case 1 of the paper: UAVs serve as edge computing servers for user equipments.
MEC = register_mission_scenario(
    MissionScenario(
        name="mec",
        cue=r"\b(?:edge\s+comput\w*|mec|offload\w*|user\s+equipments?|ues?|cpu\s+cycles|comput\w*\s+tasks?|"
        r"computing\s+(?:tasks?|services?)|mobile\s+users?|smartphones?|handsets?|edge\s+servers?|cycles)\b",
        description="UAVs act as mobile edge computing servers for user equipments that offload computation tasks",
        node_noun="users",
        task="providing mobile edge computing with task offloading to {nodes} user equipments",
        search_words="mobile edge computing MEC",
    )
)
