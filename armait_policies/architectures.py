"""The named MAIT architectures and the rule that recommends one for a scenario and a node count.

Both live in one file, :data:`ARCHITECTURES_FILE` (``armait_policies/architectures.yml``), so that the agentic
planner (``armait plan``, which ingests the rules into its knowledge base), the learned planners' recipes
(:mod:`armait.recipes`) and the rl-zoo configs (``zoo_configs/*.yml``, checked against it by
``tests/test_architectures.py``) build the same model for the same env. :func:`load_architecture_rules` reads and
validates the file; a malformed file raises a ``ValueError`` that names the field.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from armait_policies.extractor import NODE_STATES

ARCHITECTURES_FILE = Path(__file__).with_name("architectures.yml")
#: The ``MaitPolicy`` keywords an architecture may fix (the others are env facts or run settings).
ARCHITECTURE_KEYS = ("d_model", "n_heads", "n_layers", "attention_ratio", "n_decoder_layers", "extractor_kwargs")
#: The keywords every architecture states: without them the model's size would hang on ``MaitPolicy``'s defaults.
REQUIRED_KEYS = ("d_model", "n_heads", "n_layers", "attention_ratio")
#: The ``extractor_kwargs`` an architecture may fix.
EXTRACTOR_KEYS = ("locate_agents", "node_state")
#: Least value of each integer keyword (``n_decoder_layers`` 0: the encoder's tokens go straight to the heads).
_LEAST = {"d_model": 1, "n_heads": 1, "n_layers": 1, "n_decoder_layers": 0}
#: The fields of a rule (:class:`ArchitectureRule`).
RULE_KEYS = ("scenario", "min_nodes", "max_nodes", "architecture", "why")


@dataclass(frozen=True)
class ArchitectureRule:
    """The recommended architecture for the node counts ``min_nodes..max_nodes`` of one scenario.

    :param scenario: a scenario of rag's knowledge base (``data_collection``, ``mec``).
    :param architecture: the name of an architecture of the same file.
    :param why: the evidence behind the recommendation, for the planner's trace and the reader.
    :param min_nodes: the least node count the rule covers.
    :param max_nodes: the largest node count it covers; ``None`` for no bound.
    """

    scenario: str
    architecture: str
    why: str
    min_nodes: int = 1
    max_nodes: int | None = None


@dataclass(frozen=True)
class ArchitectureRules:
    """The validated content of the rules file.

    :param architectures: name -> ``MaitPolicy`` keyword arguments.
    :param rules: the recommendations, in the file's order.
    """

    architectures: Mapping[str, Mapping[str, Any]]
    rules: tuple[ArchitectureRule, ...]

    def policy_kwargs(self, name: str) -> dict[str, Any]:
        """A fresh copy of the keyword arguments of the architecture ``name`` (callers may add to it).

        :param name: an architecture of the file.
        :raises ValueError: naming the known architectures.
        """
        if name not in self.architectures:
            raise ValueError(f"architecture must be one of {sorted(self.architectures)}, got {name!r}")
        return copy.deepcopy(dict(self.architectures[name]))


def _integer(value: Any, where: str, least: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < least:
        raise ValueError(f"{where} must be an integer >= {least}, got {value!r}")


def _text(value: Any, where: str) -> None:
    if not isinstance(value, str) or not value.strip():
        raise ValueError(f"{where} must be a non-empty string, got {value!r}")


def _check_architecture(kwargs: Any, where: str) -> None:
    if not isinstance(kwargs, dict):
        raise ValueError(f"{where} must be a mapping of MaitPolicy keyword arguments, got {kwargs!r}")
    for key in kwargs:
        if key not in ARCHITECTURE_KEYS:
            raise ValueError(f"{where}.{key} is not an architecture keyword (one of {', '.join(ARCHITECTURE_KEYS)})")
    for key in REQUIRED_KEYS:
        if key not in kwargs:
            raise ValueError(f"{where}.{key} is missing")
    for key, least in _LEAST.items():
        if key in kwargs:
            _integer(kwargs[key], f"{where}.{key}", least)
    ratio = kwargs["attention_ratio"]
    if isinstance(ratio, bool) or not isinstance(ratio, (int, float)) or not 0.0 <= ratio <= 1.0:
        raise ValueError(f"{where}.attention_ratio must be a number in [0, 1], got {ratio!r}")
    if kwargs["d_model"] % kwargs["n_heads"]:
        raise ValueError(f"{where}.n_heads={kwargs['n_heads']} must divide d_model={kwargs['d_model']}")
    extractor = kwargs.get("extractor_kwargs", {})
    if not isinstance(extractor, dict):
        raise ValueError(f"{where}.extractor_kwargs must be a mapping, got {extractor!r}")
    for key, value in extractor.items():
        if key not in EXTRACTOR_KEYS:
            raise ValueError(f"{where}.extractor_kwargs.{key} is not one of {', '.join(EXTRACTOR_KEYS)}")
        if key == "locate_agents" and not isinstance(value, bool):
            raise ValueError(f"{where}.extractor_kwargs.locate_agents must be true or false, got {value!r}")
        if key == "node_state" and value not in NODE_STATES:
            raise ValueError(f"{where}.extractor_kwargs.node_state must be one of {NODE_STATES}, got {value!r}")


def _parse_rule(raw: Any, where: str, names: Mapping[str, Any]) -> ArchitectureRule:
    if not isinstance(raw, dict):
        raise ValueError(f"{where} must be a mapping with {', '.join(RULE_KEYS)}, got {raw!r}")
    for key in raw:
        if key not in RULE_KEYS:
            raise ValueError(f"{where}.{key} is not a rule field (one of {', '.join(RULE_KEYS)})")
    for key in ("scenario", "architecture", "why"):
        if key not in raw:
            raise ValueError(f"{where}.{key} is missing")
        _text(raw[key], f"{where}.{key}")
    if raw["architecture"] not in names:
        raise ValueError(f"{where}.architecture must be one of {sorted(names)}, got {raw['architecture']!r}")
    rule = ArchitectureRule(**raw)
    _integer(rule.min_nodes, f"{where}.min_nodes", 1)
    if rule.max_nodes is not None:
        _integer(rule.max_nodes, f"{where}.max_nodes", rule.min_nodes)
    return rule


def _check_coverage(rules: tuple[ArchitectureRule, ...], source: str) -> None:
    """Every scenario's node ranges must tile ``1, 2, ...``: one rule, and only one, for every node count."""
    for scenario in dict.fromkeys(rule.scenario for rule in rules):
        indices = sorted(
            (i for i, rule in enumerate(rules) if rule.scenario == scenario), key=lambda i: rules[i].min_nodes
        )
        expected: int | None = 1
        for index in indices:
            rule = rules[index]
            if expected is None:
                raise ValueError(
                    f"{source}: rules[{index}].min_nodes={rule.min_nodes} overlaps the open range (no max_nodes) of "
                    f"another rule of scenario {scenario!r}"
                )
            if rule.min_nodes != expected:
                raise ValueError(
                    f"{source}: rules[{index}].min_nodes={rule.min_nodes} must be {expected} for scenario "
                    f"{scenario!r}: its node ranges must start at 1 and leave no gap or overlap"
                )
            expected = None if rule.max_nodes is None else rule.max_nodes + 1
        if expected is not None:
            raise ValueError(
                f"{source}: rules[{indices[-1]}].max_nodes={expected - 1} must be left out: the last range of "
                f"scenario {scenario!r} must cover every larger node count"
            )


def load_architecture_rules(path: Path = ARCHITECTURES_FILE) -> ArchitectureRules:
    """Read and validate the rules file.

    :param path: the file (default: the shipped :data:`ARCHITECTURES_FILE`).
    :return: its architectures and rules.
    :raises ValueError: naming the file and the field that is missing, unknown or out of range, or the rule whose
        node range leaves a gap or overlaps another of its scenario.
    """
    source = path.name
    content = yaml.safe_load(path.read_text(encoding="utf-8"))
    if not isinstance(content, dict) or set(content) != {"architectures", "rules"}:
        found = sorted(content) if isinstance(content, dict) else type(content).__name__
        raise ValueError(f"{source} must be a mapping with the keys 'architectures' and 'rules', got {found}")
    architectures, raw_rules = content["architectures"], content["rules"]
    if not isinstance(architectures, dict) or not architectures:
        raise ValueError(f"{source}: architectures must be a non-empty mapping of names, got {architectures!r}")
    for name, kwargs in architectures.items():
        _text(name, f"{source}: the name of architectures.{name}")
        _check_architecture(kwargs, f"{source}: architectures.{name}")
    if not isinstance(raw_rules, list) or not raw_rules:
        raise ValueError(f"{source}: rules must be a non-empty list, got {raw_rules!r}")
    rules = tuple(_parse_rule(raw, f"{source}: rules[{index}]", architectures) for index, raw in enumerate(raw_rules))
    _check_coverage(rules, source)
    return ArchitectureRules(architectures=architectures, rules=rules)
