"""The recommended MAIT architecture has one source, ``armait_policies/architectures.yml``.

The planner's knowledge base, the learned planners' recipes and every rl-zoo config that builds a ``MaitPolicy``
must agree with it; a malformed file is refused with a ``ValueError`` that names the field. No Qdrant here: the
knowledge documents are read as ingestion would read them.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest
import yaml
from gymnasium.envs.registration import load_env_creator

import armait_envs  # noqa: F401 - registers the armait env ids
from armait.recipes import CPU_POLICY, DEEP_CPU_POLICY, PAPER_ENCODERS
from armait.zoo.hyperparams import load_hyperparams, resolve_section
from armait.zoo.registry import ZOO_CONFIG_DIR
from armait_policies.architectures import (
    ARCHITECTURE_KEYS,
    ARCHITECTURES_FILE,
    EXTRACTOR_KEYS,
    load_architecture_rules,
)
from armait_rag.knowledge_base import KNOWLEDGE_DIR, architecture_rules, markdown_documents, parse_rules
from armait_rag.spec import ARCHITECTURE_FIELDS, pick_architecture

ROOT = Path(__file__).resolve().parents[1]
#: MaitPolicy sections of the zoo configs that no rule covers, with the reason: the rules are per UAV scenario.
NOT_A_SCENARIO = {("tgrpo.yml", "highway-fast-v0")}  # highway-env's token Box of 10 vehicles


def architecture_of(policy_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The keys of ``policy_kwargs`` that an architecture fixes (in ``extractor_kwargs`` too), unset ones left out."""
    chosen = {key: policy_kwargs[key] for key in ARCHITECTURE_KEYS if key in policy_kwargs}
    if "extractor_kwargs" in chosen:
        chosen["extractor_kwargs"] = {k: v for k, v in chosen["extractor_kwargs"].items() if k in EXTRACTOR_KEYS}
    return chosen


def scenarios() -> dict[str, dict[str, Any]]:
    """Env entry point -> the ``kind: scenario`` card of rag's knowledge base (scenario name, node parameter)."""
    cards = [rule for doc in markdown_documents() for rule in parse_rules(doc.content) if rule["kind"] == "scenario"]
    return {gym.spec(card["env_id"]).entry_point: card for card in cards}


def maitpolicy_sections() -> list[tuple[str, str, dict[str, Any]]]:
    """``(file name, env id, section)`` of every zoo config section whose policy is ``MaitPolicy``."""
    return [
        (path.name, env_id, section)
        for path in sorted(ZOO_CONFIG_DIR.glob("*.yml"))
        for env_id, section in load_hyperparams(path).items()
        if str(section.get("policy", "")).endswith("MaitPolicy")
    ]


def test_the_file_names_the_cpu_models_and_the_papers_stacks() -> None:
    rules = load_architecture_rules()
    assert set(rules.architectures) == {
        "mait-cpu",
        "mait-cpu-6",
        "mait-cpu-8",
        "mait-cpu-10",
        "mait-cpu-6-h67",
        "mait-cpu-15-0.3",
        "mait-mec-moves",
        "mait-mec-continuous",
        "mait-mec-continuous-4",
        "mait-15-0.3",
        "mait-10-0.7",
        "mait-64-4-0.7",
        "mait-64-3-0.7",
        "mait-32-2",
    }
    # a rule for every scenario of rag's knowledge base, and no other (a misspelt scenario would match no spec)
    assert {rule.scenario for rule in rules.rules} == {card["scenario"] for card in scenarios().values()}
    assert all(rule.why.strip() for rule in rules.rules)
    # rag's spec checks the same keys that the file may set
    assert set(ARCHITECTURE_FIELDS) == set(ARCHITECTURE_KEYS)


def test_the_reproduce_budgets_name_their_architectures() -> None:
    """Tables II and III share one named MAIT per budget; Table V's encoders take mait-cpu's width."""
    from armait.experiments.control import MEC_BUDGETS
    from armait.experiments.routing import BUDGETS

    rules = load_architecture_rules()
    for budget in MEC_BUDGETS.values():  # Table II's budgets too: both tables train on MEC_BUDGETS
        policy = {key: value for key, value in budget.as_dict()["policy"].items() if key != "encoder_kwargs"}
        assert policy == rules.policy_kwargs(budget.architecture)
    assert MEC_BUDGETS["paper"].architecture == "mait-10-0.7"  # the paper's Case 1 stack
    assert {budget.architecture for budget in BUDGETS.values()} == {"mait-cpu"}


def test_recipes_take_their_models_from_the_file() -> None:
    from armait_envs.data_collection import UavDataCollectionEnv

    rules = load_architecture_rules()
    static = {"static_node_features": UavDataCollectionEnv.N_STATIC_NODE_FEATURES}
    assert {**rules.policy_kwargs("mait-cpu"), **static} == CPU_POLICY
    assert {**rules.policy_kwargs("mait-cpu-6"), **static} == DEEP_CPU_POLICY
    from armait.recipes import MEC_POLICY

    assert {k: v for k, v in MEC_POLICY.items() if k not in ("encoding", "static_node_features")} == (
        rules.policy_kwargs("mait-mec-moves")
    )
    assert {name: rules.policy_kwargs(name) for name in ("mait-15-0.3", "mait-10-0.7")} == PAPER_ENCODERS
    # the names say what the paper's stacks are
    for name, stack in PAPER_ENCODERS.items():
        assert name == f"mait-{stack['n_layers']}-{stack['attention_ratio']}"


def test_the_rule_recommends_the_measured_model_for_data_collection() -> None:
    """What the learned-planner work measured: the 6-layer attention-only model up to N = 500, where the shipped
    planners were measured, and the 6-layer hybrid above, where it beat it after the same training (docs/scale.md);
    MEC keeps the paper's rule."""
    blocks = [architecture_rules()]
    for n_nodes in (1, 50, 100, 500):
        assert pick_architecture(blocks, "data_collection", n_nodes)["architecture"] == "mait-cpu-6"
    for n_nodes in (501, 5000):
        assert pick_architecture(blocks, "data_collection", n_nodes)["architecture"] == "mait-cpu-6-h67"
    assert pick_architecture(blocks, "mec", 200)["architecture"] == "mait-10-0.7"
    assert pick_architecture(blocks, "mec", 300)["architecture"] == "mait-10-0.7"
    assert pick_architecture(blocks, "mec", 301)["architecture"] == "mait-15-0.3"
    assert pick_architecture(blocks, "highway", 10) is None


def test_every_zoo_config_of_maitpolicy_follows_the_rule() -> None:
    """Each section names the rule's architecture and copies none of it: its keys come from architectures.yml and
    the static node features from the env (:func:`armait.zoo.hyperparams.resolve_section`)."""
    by_entry_point = scenarios()
    blocks = [architecture_rules()]
    uncovered, checked = set(), 0
    for file_name, env_id, section in maitpolicy_sections():
        registered = gym.registry.get(env_id)
        card = by_entry_point.get(registered.entry_point) if registered is not None else None
        if card is None:
            uncovered.add((file_name, env_id))
            continue
        n_nodes = {**registered.kwargs, **section.get("env_kwargs", {})}[card["node_param"]]
        rule = pick_architecture(blocks, card["scenario"], n_nodes)
        where = f"{file_name} {env_id} (N = {n_nodes})"
        assert section.get("architecture") == rule["architecture"], where
        copies = set(section.get("policy_kwargs") or {}) & {*ARCHITECTURE_KEYS, "static_node_features"}
        assert not copies, f"{where}: policy_kwargs copies {sorted(copies)}"
        kwargs = resolve_section(section, env_id)["policy_kwargs"]
        assert architecture_of(kwargs) == rule["policy_kwargs"], where
        # With node_state "mask" the dynamic node features never reach the decoder: the static ones must be all there.
        assert kwargs["static_node_features"] == load_env_creator(registered.entry_point).N_STATIC_NODE_FEATURES
        checked += 1
    assert checked >= 5  # tgrpo.yml and ppo.yml: MEC, N = 100 and N = 500 data collection


def test_the_knowledge_files_hold_no_numbers_of_their_own() -> None:
    """The markdown keeps the prose; ingestion writes the file's rules in place of the marker, once."""
    for path in KNOWLEDGE_DIR.glob("*.md"):
        assert not [rule for rule in parse_rules(path.read_text()) if rule["kind"] == "architecture"], path.name
    ingested = [
        rule for doc in markdown_documents() for rule in parse_rules(doc.content) if rule["kind"] == "architecture"
    ]
    assert ingested == [architecture_rules()]


def test_the_file_is_declared_package_data() -> None:
    tomllib = pytest.importorskip("tomllib", reason="tomllib (reads pyproject.toml) needs Python 3.11")

    patterns = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert ARCHITECTURES_FILE.name in patterns["armait_policies"]


def _shipped() -> dict[str, Any]:
    return yaml.safe_load(ARCHITECTURES_FILE.read_text())


def _drop(content: dict[str, Any], *keys: str | int) -> None:
    *parents, last = keys
    for key in parents:
        content = content[key]
    del content[last]


def _set(content: dict[str, Any], value: Any, *keys: str | int) -> None:
    *parents, last = keys
    for key in parents:
        content = content[key]
    content[last] = value


MALFORMED = [
    (lambda c: _drop(c, "rules"), "'architectures' and 'rules'"),
    (lambda c: _set(c, {}, "architectures"), "architectures must be a non-empty mapping"),
    (lambda c: _drop(c, "architectures", "mait-cpu", "n_layers"), r"architectures\.mait-cpu\.n_layers is missing"),
    (lambda c: _set(c, 3, "architectures", "mait-cpu", "depth"), r"architectures\.mait-cpu\.depth is not"),
    (lambda c: _set(c, 0, "architectures", "mait-cpu", "n_layers"), r"architectures\.mait-cpu\.n_layers must be"),
    (lambda c: _set(c, "3", "architectures", "mait-cpu", "n_layers"), r"architectures\.mait-cpu\.n_layers must be"),
    (lambda c: _set(c, 1.5, "architectures", "mait-10-0.7", "attention_ratio"), r"mait-10-0\.7\.attention_ratio"),
    (lambda c: _set(c, 7, "architectures", "mait-cpu", "n_heads"), r"mait-cpu\.n_heads=7 must divide d_model"),
    (lambda c: _set(c, -1, "architectures", "mait-cpu", "n_decoder_layers"), r"mait-cpu\.n_decoder_layers"),
    (
        lambda c: _set(c, "edges", "architectures", "mait-cpu", "extractor_kwargs", "node_state"),
        r"mait-cpu\.extractor_kwargs\.node_state",
    ),
    (
        lambda c: _set(c, 64, "architectures", "mait-cpu", "extractor_kwargs", "cache_size"),
        r"mait-cpu\.extractor_kwargs\.cache_size",
    ),
    (lambda c: _set(c, "mait-20", "rules", 0, "architecture"), r"rules\[0\]\.architecture must be one of"),
    (lambda c: _drop(c, "rules", 1, "why"), r"rules\[1\]\.why is missing"),
    (lambda c: _set(c, " ", "rules", 1, "why"), r"rules\[1\]\.why must be a non-empty string"),
    (lambda c: _set(c, 10, "rules", 0, "n_nodes"), r"rules\[0\]\.n_nodes is not a rule field"),
    (lambda c: _set(c, 600, "rules", 1, "min_nodes"), r"rules\[1\]\.min_nodes=600 must be 501"),  # a gap
    (lambda c: _set(c, 200, "rules", 3, "min_nodes"), r"rules\[3\]\.min_nodes=200 must be 301"),  # an overlap
    (lambda c: _set(c, 0, "rules", 2, "max_nodes"), r"rules\[2\]\.max_nodes must be an integer >= 1"),
    (lambda c: _set(c, 9000, "rules", 3, "max_nodes"), r"rules\[3\]\.max_nodes=9000 must be left out"),
    (lambda c: _drop(c, "rules", 0, "max_nodes"), r"rules\[1\]\.min_nodes=501 overlaps the open range"),
]


@pytest.mark.parametrize(("mutate", "message"), MALFORMED, ids=[message for _, message in MALFORMED])
def test_a_malformed_file_names_the_field(tmp_path: Path, mutate: Any, message: str) -> None:
    content = copy.deepcopy(_shipped())
    mutate(content)
    path = tmp_path / ARCHITECTURES_FILE.name
    path.write_text(yaml.safe_dump(content, sort_keys=False))
    with pytest.raises(ValueError, match=message):
        load_architecture_rules(path)


def test_describe_layout_says_when_a_mait_stack_has_no_mamba_layer():
    from armait_policies.encoders import describe_layout

    assert describe_layout(6, 1.0) == "attention-only configuration (6 attention layers, no Mamba layer)"
    assert describe_layout(6, 0.0) == "Mamba-only configuration (6 Mamba layers, no attention layer)"
    # layer_layout rounds 0.33 x 6 = 1.98 to 2 attention layers
    assert describe_layout(6, 0.33) == "hybrid configuration (2 attention and 4 Mamba layers)"
    assert describe_layout(15, 0.3) == "hybrid configuration (5 attention and 10 Mamba layers)"
