"""The training configurations have one source, ``armait/configuration.yml`` (issue 38 item 2).

The recipes and the budgets are read from it with their recorded values unchanged; the rl-zoo configs and the agentic
planner's training rules agree with it; a malformed file is refused with a ``ValueError`` that names the field; the
whole-groups rule of T-GRPO is written once.
"""

from __future__ import annotations

import copy
import hashlib
import inspect
import json
from pathlib import Path
from typing import Any

import pytest
import yaml

from armait.configuration import CONFIGURATION_FILE, load_configuration
from armait.experiments.budgets import ControlBudget, HighwayBudget, RoutingBudget, budgets_of
from armait.experiments.framework import MODES
from armait.recipes import CASES, CONFIGURATION, RECIPES, Recipe, recipes_of
from armait.zoo.hyperparams import load_hyperparams, resolve_section
from armait.zoo.registry import ZOO_CONFIG_DIR
from armait_rag.cards import env_card
from armait_rag.knowledge_base import KNOWLEDGE_DIR, parse_rules
from sb3_tgrpo import TGRPO

ROOT = Path(__file__).resolve().parents[1]
BUDGET_TYPES = {"routing": RoutingBudget, "control": ControlBudget, "highway": HighwayBudget}
#: The env of each case the agentic planner designs for (its action type picks the planner's training rule); the
#: ``mec`` case trains the move-choice wrapper, which the planner does not design.
PLANNED_CASES = {"data_collection": "armait/UavDataCollection-v0", "mec-continuous": "armait/UavMec-v0"}

#: sha256 (first 16 hex digits) of each recipe's ``[to_dict(), tgrpo_arguments()]`` as sorted JSON, recorded from the
#: Python table the file replaced: a shipped or recorded run's settings must not move.
RECIPE_DIGESTS = {
    "dc50-l6": "2ba9162962696a52",
    "dc100-l6": "04e407a744a3e7a5",
    "dc200-l6": "059cbd687e084a74",
    "dc50-h67": "6b952f79c7d16f2c",
    "dc100-h67": "75561aa71d18048b",
    "dc200-h67": "e545d20f78f4ce85",
    "dcsec-l6": "ae1a4d974f366d0e",
    "dcsec-h67": "8ffb110f771b9aa6",
    "dcsec2-l6": "7bd84e6138a6bc38",
    "dc50-p15": "c44c3f129a5ac35f",
    "dc50-dar": "9856e2f876d01834",
    "dc100-dar": "4278342e6c3584e5",
    "dc50-l8": "57bf163e067617b3",
    "dc100-l8": "1faa64f61d6a6749",
    "dc50-l10": "244d60fe27921f3d",
    "dc50-l6-anneal": "40180a303572e808",
    "dc50-base": "55fb9bc2a72d57ff",
    "dc50": "5775634a117cba33",
    "dc100": "489019d80b6b156f",
    "dc50-anneal": "bd127b3899fe03f1",
    "dc100-anneal": "ef25973f9e16e7c7",
    "dc50-long": "ee707336355e6377",
    "dc200": "d627866f55ec0b57",
    "dc500": "731b00c07eeeb8b0",
    "mec100": "4253b8500cd6de54",
    "mec100-continuous": "33055b84a119884b",
    "mec100-continuous-bc": "b8b02e542003fc16",
}
#: The same digest of each budget's ``as_dict()`` (what an experiment records in its settings), by experiment and scale.
BUDGET_DIGESTS = {
    ("routing", "smoke"): "131600a9774d715c",
    ("routing", "quick"): "d1656a02583ff492",
    ("routing", "default"): "26b47faf99ef5be0",
    ("routing", "paper"): "ffb38d675509115a",
    ("control", "smoke"): "9f5327573e372987",
    ("control", "quick"): "76f6bab87bb83f8a",
    ("control", "default"): "fabbb52348626a5a",
    ("control", "paper"): "1f34927850432ed6",
    ("highway", "smoke"): "05dc5be046293fe4",
    ("highway", "quick"): "7097884a0693841c",
    ("highway", "default"): "e959b1df85846990",
    ("highway", "paper"): "77e55ff25da5140d",
}


def digest(value: Any) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()[:16]


def test_every_recipe_keeps_its_recorded_settings() -> None:
    found = {name: digest([recipe.to_dict(), recipe.tgrpo_arguments()]) for name, recipe in RECIPES.items()}
    assert found == RECIPE_DIGESTS


def test_every_budget_keeps_its_recorded_settings() -> None:
    found = {
        (experiment, scale): digest(budget.as_dict())
        for experiment, cls in BUDGET_TYPES.items()
        for scale, budget in budgets_of(experiment, cls).items()
    }
    assert found == BUDGET_DIGESTS
    assert {experiment: tuple(scales) for experiment, scales in CONFIGURATION.budgets.items()} == dict.fromkeys(
        BUDGET_TYPES, MODES
    )


def test_the_tgrpo_arguments_come_from_the_file() -> None:
    """No T-GRPO default is written in ``Recipe.tgrpo_arguments``: each comes from the file's profile of the recipe's
    training case, the recipe's own fields or its ``tgrpo_kwargs``, and each names a ``TGRPO`` argument."""
    source = inspect.getsource(Recipe.tgrpo_arguments)
    parameters = inspect.signature(TGRPO.__init__).parameters
    for profile, arguments in CONFIGURATION.tgrpo.items():
        for key in arguments:
            assert key in parameters, (profile, key)
            assert f'"{key}"' not in source, key
    assert {case.tgrpo_profile for case in CASES.values()} == set(CONFIGURATION.tgrpo)  # none unused
    derived = {"group_size", "n_steps", "learning_rate", "check_shared_start"}
    for recipe in RECIPES.values():
        expected = {**CONFIGURATION.tgrpo[CASES[recipe.case].tgrpo_profile], **recipe.tgrpo_kwargs}
        arguments = recipe.tgrpo_arguments()
        assert {key: arguments[key] for key in set(arguments) - derived} == expected, recipe.name


@pytest.mark.parametrize(
    ("env_id", "recipe", "n_groups"),
    [
        ("armait/UavMec-v0", "mec100-continuous", 16),
        ("armait/UavDataCollection-v0", "dc50-l6", 4),
        ("armait/UavDataCollection500-v0", "dc50-l6", 2),  # as the shipped N = 500 stage, dc500
    ],
)
def test_the_zoo_sections_carry_the_shipped_recipes(env_id: str, recipe: str, n_groups: int) -> None:
    """``armait train --algo tgrpo`` trains with the shipped planners' T-GRPO settings."""
    shipped = RECIPES[recipe]
    arguments = shipped.tgrpo_arguments()
    section = resolve_section(load_hyperparams(ZOO_CONFIG_DIR / "tgrpo.yml")[env_id], env_id)
    assert section["n_envs"] == n_groups * shipped.group_size
    compared = [key for key in section if key in arguments]
    assert {"group_size", "learning_rate", "batch_size", "n_epochs", "gamma", "kl_coef"} <= set(compared)
    assert {key: section[key] for key in compared} == {key: arguments[key] for key in compared}
    if shipped.case == "data_collection":  # the MEC section takes the rule's model, not the small shipped one
        assert section["policy_kwargs"] == shipped.policy_kwargs


def test_the_planners_training_rules_are_the_shipped_group_sizes() -> None:
    """The agentic planner recommends the group size that ships (the paper's 8 and 4 are not what was measured)."""
    rules = [
        rule for rule in parse_rules((KNOWLEDGE_DIR / "tgrpo_training.md").read_text()) if rule["kind"] == "training"
    ]
    recommended = {item["action_type"]: item["group_size"] for rule in rules for item in rule["rules"]}
    zoo = load_hyperparams(ZOO_CONFIG_DIR / "tgrpo.yml")
    for case, env_id in PLANNED_CASES.items():
        action_type = env_card(env_id).action_type
        assert {recipe.group_size for recipe in RECIPES.values() if recipe.case == case} == {recommended[action_type]}
        assert zoo[env_id]["group_size"] == recommended[action_type], env_id
    assert set(recommended) == {"discrete", "continuous"}


def test_the_planners_hyperparameters_are_the_shipped_zoo_sections() -> None:
    """The T-GRPO settings the agentic planner writes for each action type are those of the env's shipped rl-zoo
    section (zoo_configs/tgrpo.yml, which carries the shipped recipes, above), TGRPO's own default where the section
    leaves one out; the round and the budget too."""
    (block,) = [
        rule
        for rule in parse_rules((KNOWLEDGE_DIR / "tgrpo_training.md").read_text())
        if rule["kind"] == "hyperparameters"
    ]
    recommended = {rule["action_type"]: rule for rule in block["rules"]}
    defaults = {name: parameter.default for name, parameter in inspect.signature(TGRPO.__init__).parameters.items()}
    zoo = load_hyperparams(ZOO_CONFIG_DIR / "tgrpo.yml")
    for env_id in PLANNED_CASES.values():
        rule, section = recommended[env_card(env_id).action_type], zoo[env_id]
        values = {"batch_size": None, **rule["values"]}  # the spec's default: the whole round as one minibatch
        assert values == {key: section.get(key, defaults[key]) for key in values}, env_id
        assert rule["n_groups"] * section["group_size"] == section["n_envs"], env_id
        assert rule["n_timesteps"] == section["n_timesteps"], env_id
        tuned = {"learning_rate", "n_epochs", "batch_size", "gamma", "kl_coef", "max_grad_norm", "loss_aggregation"}
        assert tuned <= set(values) and (set(section) & set(defaults)) - {
            "policy",
            "env",
            "group_size",
            "policy_kwargs",
        } <= set(values)
    assert set(recommended) == {"discrete", "continuous"}


def test_the_file_is_declared_package_data() -> None:
    tomllib = pytest.importorskip("tomllib", reason="tomllib (reads pyproject.toml) needs Python 3.11")

    patterns = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert CONFIGURATION_FILE.name in patterns["armait"]


def _set(content: dict[str, Any], value: Any, *keys: str) -> None:
    *parents, last = keys
    for key in parents:
        content = content[key]
    if value is None:
        del content[last]
    else:
        content[last] = value


MALFORMED = [
    ((1, "extra"), r"must be a mapping with the keys tgrpo, templates, recipes, budgets"),
    (("1e-5", "recipes", "dc50", "learning_rate"), r"recipes\.dc50\.learning_rate must be a finite number, got '1e-5'"),
    ((4, "recipes", "dc50", "group_sise"), r"recipes\.dc50\.group_sise is not a field of Recipe"),
    ((None, "recipes", "dc50", "case"), r"recipes\.dc50\.case must be a name, got None"),
    (("toy", "recipes", "dc50", "case"), r"recipes\.dc50\.case must be one of"),
    (("mait-99", "recipes", "dc50", "architecture"), r"recipes\.dc50\.architecture: architecture must be one of"),
    ((3, "recipes", "dc50", "policy_kwargs"), r"recipes\.dc50\.policy_kwargs must be a mapping"),
    ((1.5, "recipes", "dc50", "n_groups"), r"recipes\.dc50\.n_groups must be an integer, got 1\.5"),
    ((9, "recipes", "dc50", "symmetries"), r"recipes\.dc50: symmetries must be in \[1, 8\]"),
    ((None, "tgrpo", "distinct-starts"), r"tgrpo lacks the profiles of the training cases \{'data_collection'"),
    ((None, "budgets", "routing", "quick", "train_n"), r"budgets\.routing\.quick\.train_n is missing"),
    ((340.0, "budgets", "routing", "quick", "storage_paper_mb"), r"routing\.quick\.storage_paper_mb must be a list"),
    ((True, "budgets", "control", "smoke", "timesteps"), r"budgets\.control\.smoke\.timesteps must be an integer"),
    (("fast", "budgets", "highway", "smoke", "steps_per_s"), r"highway\.smoke\.steps_per_s must be a finite number"),
]


@pytest.mark.parametrize(("mutation", "message"), MALFORMED, ids=[message for _, message in MALFORMED])
def test_a_malformed_file_names_the_field(tmp_path: Path, mutation: tuple[Any, ...], message: str) -> None:
    content = copy.deepcopy(yaml.safe_load(CONFIGURATION_FILE.read_text()))
    _set(content, *mutation)
    path = tmp_path / CONFIGURATION_FILE.name
    path.write_text(yaml.safe_dump(content, sort_keys=False))
    with pytest.raises(ValueError, match=message):
        configuration = load_configuration(path)
        recipes_of(configuration)
        for experiment, cls in BUDGET_TYPES.items():
            budgets_of(experiment, cls, configuration)


def test_the_whole_groups_rule_is_written_once() -> None:
    """The algorithm, the planner's spec and the study's sampler refuse or avoid the same layouts, in the same words."""
    from armait_rag.spec import TrainingSpec
    from sb3_tgrpo.buffers import check_whole_groups, splits_into_groups

    with pytest.raises(ValueError, match="n_envs=6 is not a multiple of group_size=4"):
        check_whole_groups(6, 4)
    training = {
        "action_type": "discrete", "group_size": 4, "n_envs": 6, "n_timesteps": 100, "learning_rate": 1e-3,
        "n_epochs": 1, "batch_size": 8, "gamma": 1.0, "clip_range": 0.2, "kl_coef": 0.0, "n_steps": 10,
    }  # fmt: skip
    with pytest.raises(ValueError, match="n_envs=6 is not a multiple of group_size=4"):
        TrainingSpec.model_validate(training)
    assert [size for size in range(2, 13) if splits_into_groups(12, size)] == [2, 3, 4, 6, 12]
