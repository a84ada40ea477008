"""The scenario registry: what every command needs to know of a scenario, in one object per scenario, keyed by its
name (RL4CO keys its registries by ``env.name``).

A :class:`Scenario` bundles its env, the words a mission names it by (:class:`armait_rag.scenarios.MissionScenario`),
its classical baselines, its shipped learned planner, its training cases (:class:`TrainingCase`, one per
``Recipe.case``), its ``armait solve`` body, and the result columns, summary and plots of its report. ``armait run``
(and ``armait demo``), ``armait solve``, ``armait train-planner`` and the recipes look a scenario up here; none of them
branches on a scenario's name. docs/extending.md walks through adding one.
"""

from __future__ import annotations

import abc
import argparse
from collections.abc import Iterator, Mapping
from typing import Any, ClassVar, Protocol

import gymnasium as gym
import numpy as np

from armait_envs.baselines import Baseline
from armait_envs.contract import EPISODE_ENERGY_KEY, ArmaitEnv, unwrapped_armait_env
from armait_rag.scenarios import MissionScenario, register_mission_scenario

#: The name of the learned planner in every comparison.
LEARNED = "mait+tgrpo"


class Recipe(Protocol):
    """What a training case reads of its recipe (:class:`armait.recipes.Recipe`, which looks its case up here)."""

    env_kwargs: dict[str, Any]
    move_kwargs: dict[str, Any]
    group_size: int
    n_groups: int
    imitation_episodes: int
    imitation_steps: int
    imitation_expert: str | None
    imitation_learning_rate: float | None
    imitation_batch_size: int | None
    shared_state: bool

    @property
    def n_devices(self) -> int:
        """The data-collection env's N."""

    def member_symmetries(self) -> list[int]:
        """The symmetry each env of the training VecEnv sees."""


class TrainingCase(abc.ABC):
    """What a ``train-planner`` run needs to know of its case study: the validation env, the training VecEnv, the
    reference the curve compares with, how a trained policy becomes a planner and how that planner is scored."""

    #: Final ``info`` counts whose means the curve records beside the energy (what a valid plan keeps at zero).
    validity_keys: tuple[str, ...] = ()
    #: The profile of the ``tgrpo`` section of ``armait/configuration.yml`` the case's recipes train with (their
    #: ``tgrpo_kwargs`` win): ``distinct-starts`` or ``process-supervision``.
    tgrpo_profile: str
    #: The static features of the case's node tokens, which its policy reads and no architecture fixes (``None``: the
    #: policy reads its tokens' own features).
    static_node_features: int | None = None
    #: Whether a recipe may give each group member its own symmetry of the instance (``Recipe.symmetries``).
    symmetric: bool = False
    #: Whether a recipe may make a group's members share one state at every slot (``Recipe.shared_state``).
    shares_state: bool = False
    #: The experts :meth:`warm_start` can clone on ``Recipe.imitation_episodes`` episodes (which it then holds), by
    #: ``Recipe.imitation_expert`` name, the first when none is named; empty: it clones none.
    experts: tuple[str, ...] = ()

    @abc.abstractmethod
    def env_params(self) -> dict[str, Any]:
        """The parameters ``--set env.NAME`` may name, by name (the env's ``PARAMS``)."""

    @abc.abstractmethod
    def n_tokens(self, recipe: Recipe) -> int:
        """The tokens one observation holds, which the encoder attends over."""

    def check_vec_size(self, recipe: Recipe, n_envs: int, sizes: str) -> None:  # noqa: B027 - optional hook
        """Refuse a training VecEnv of ``n_envs`` envs that this case cannot hold (nothing by default).

        :param sizes: the settings that made ``n_envs``, for the message
        :raises ValueError: naming the settings and the bound
        """

    @abc.abstractmethod
    def horizon(self, recipe: Recipe) -> int:
        """The most decisions one episode takes (T-GRPO's ``n_steps``)."""

    @abc.abstractmethod
    def validation_env(self, recipe: Recipe) -> Any:
        """The env that scores validation plans."""

    @abc.abstractmethod
    def make_venv(self, recipe: Recipe) -> Any:
        """The training VecEnv (``group_size x n_groups`` envs)."""

    @abc.abstractmethod
    def reference(self, recipe: Recipe, instances: list[dict[str, np.ndarray]], pyvrp_s: float) -> tuple[str, list]:
        """(name, energy in J of each instance) of the curve's reference."""

    @abc.abstractmethod
    def planner(self, policy: Any, recipe: Recipe, metadata: dict[str, Any]) -> Any:
        """The planner (greedy decoding) of the policy being trained, as the curve scores and the run ships it."""

    def score(self, planner: Any, recipe: Recipe, instances: list[dict[str, np.ndarray]]) -> dict[str, Any]:
        """``energy_j`` of every instance and the mean of the case's validity counts."""
        env = self.validation_env(recipe)
        infos = [planner.evaluate(env, inst, seed=0) for inst in instances]
        scores: dict[str, Any] = {"energy_j": [float(info[EPISODE_ENERGY_KEY]) for info in infos]}
        scores.update({key: float(np.mean([info[key] for info in infos])) for key in self.validity_keys})
        return scores

    def warm_start(self, model: Any, recipe: Recipe, seed: int) -> None:  # noqa: B027 - optional hook
        """Prepare a fresh model before its first chunk (nothing by default)."""


class Scenario(abc.ABC):
    """One scenario: its env, its mission words, its planners and its report (the module docstring lists them).

    A subclass sets the class attributes and :meth:`baselines` and :meth:`solve`; the other methods have the
    defaults a scenario without shipped checkpoints, plots or plan files needs.
    """

    #: How missions name the scenario (registered with rag by :func:`register_scenario`).
    mission: ClassVar[MissionScenario]
    #: The gymnasium id of the scenario's env, as specs and scenario cards name it.
    env_id: ClassVar[str]
    #: The env's class, for :func:`scenario_of`.
    env_class: ClassVar[type[ArmaitEnv]]
    #: The training cases of its recipes: ``Recipe.case`` -> the case.
    training_cases: ClassVar[Mapping[str, TrainingCase]] = {}
    #: Whether its plans are routes (``DIR/plan.json`` and route mission files) rather than per-slot trajectories.
    routing: ClassVar[bool] = False
    #: Where ``--anchor-latlon`` puts the mission on the map, in the report's words.
    anchor_point: ClassVar[str] = "area's centre"

    def area_sides(self, env: gym.Env) -> tuple[float, float]:
        """The width and height in metres of the area ``env`` (or the env it wraps) plans in, whose centre
        ``--anchor-latlon`` places.

        :raises ValueError: for a scenario that does not say (``--anchor-latlon`` is then refused)
        """
        raise ValueError(f"--anchor-latlon: scenario {self.name!r} does not say the size of its area")

    @property
    def name(self) -> str:
        """The scenario's name (its mission scenario's)."""
        return self.mission.name

    @property
    def columns(self) -> tuple[tuple[str, str, str], ...]:
        """The result columns of its tables: (row key, header, format), the env's own."""
        return self.env_class.ROW_COLUMNS

    def make_env(self, env_kwargs: Mapping[str, Any]) -> ArmaitEnv:
        """The scenario's env with ``env_kwargs``, unwrapped.

        :raises ValueError: naming the parameter the env refuses.
        """
        return unwrapped_armait_env(gym.make(self.env_id, **env_kwargs))

    @abc.abstractmethod
    def baselines(self, time_limit: float) -> dict[str, Baseline]:
        """The classical planners ``armait run`` compares the learned one with, by name.

        :param time_limit: the search seconds per instance of a planner that searches (``--time-limit``).
        """

    def shipped_planner(self, env_kwargs: Mapping[str, Any], search: str, device: str) -> Baseline | None:
        """The shipped checkpoint's planner for a mission of ``env_kwargs``, or None when none serves it.

        :param env_kwargs: the planned env's arguments.
        :param search: the ``--search`` preset.
        :param device: the torch device it plans on.
        """
        return None

    def shipped_words(self, planner: Any, search: str) -> tuple[str, str]:
        """How the report names a shipped planner: its decoding, and the words before the checkpoint's name.

        :param planner: what :meth:`shipped_planner` returned.
        :param search: the ``--search`` preset.
        """
        return f"{search} search", ""

    def recorder(self, env: ArmaitEnv) -> Any:
        """A wrapper of ``env`` that keeps each episode's UAV path for the plots (``take(instance)``), or None."""
        return None

    def summary(self, header: list[str], cells: list[list[str]], n_instances: int, learned_label: str) -> str:
        """The report's first sentence: the learned planner's mean energy against the best baseline's.

        :param header: the table's header (the planner's name first, then :attr:`columns`).
        :param cells: the table's formatted rows, the learned planner first.
        :param n_instances: the held-out instances.
        :param learned_label: how the learned planner was obtained.
        """
        key, unit = self.env_class.ENERGY_COLUMN
        column = 1 + [name for name, _, _ in self.columns].index(key)
        learned, *others = cells
        best = min(others, key=lambda row: float(row[column]))
        plural = "s" if n_instances != 1 else ""
        return (
            f"The learned planner ({learned_label}) uses {learned[column]} {unit} on average over {n_instances} "
            f"held-out instance{plural}; the best baseline, {best[0]}, uses {best[column]} {unit}."
        )

    def budget_note(self, time_limit: float) -> str:
        """What the report says of the baselines' search budget (nothing by default)."""
        return ""

    def plan_images(self, comparison: dict[str, Any], anchor: tuple[float, float] | None) -> list[Any]:
        """The report's plots of each planner's plan of the first held-out instance (none by default).

        :param comparison: what ``armait run`` flew (``env``, ``instances``, ``results``, ``paths``).
        :param anchor: the ``--anchor-latlon`` point, or None.
        """
        return []

    def plan_record(self, comparison: dict[str, Any]) -> dict[str, Any] | None:
        """What ``DIR/plan.json`` holds of the plans, or None for no such file (the default)."""
        return None

    @abc.abstractmethod
    def solve(self, args: argparse.Namespace) -> int:
        """The body of ``armait solve --scenario NAME``.

        :raises ValueError: (``armait.solve.InputError``) naming the option that is wrong.
        """


_SCENARIOS: dict[str, Scenario] = {}


def register_scenario(scenario: Scenario) -> Scenario:
    """Make ``scenario`` one every command can look up (and its mission words one the planner reads).

    :param scenario: the scenario.
    :return: ``scenario``.
    :raises ValueError: when another scenario has its name, or a training case of another scenario has the name of
        one of its own.
    """
    if _SCENARIOS.get(scenario.name, scenario) is not scenario:
        raise ValueError(f"scenario {scenario.name!r} is registered already")
    for case in scenario.training_cases:
        owner = next((other for other in _SCENARIOS.values() if case in other.training_cases), scenario)
        if owner is not scenario:
            raise ValueError(f"training case {case!r} of scenario {scenario.name!r} is scenario {owner.name!r}'s")
    register_mission_scenario(scenario.mission)
    _SCENARIOS[scenario.name] = scenario
    return scenario


def scenario_names() -> tuple[str, ...]:
    """The registered scenarios' names, in the order they were registered."""
    return tuple(_SCENARIOS)


def get_scenario(name: str) -> Scenario:
    """The registered scenario ``name``.

    :raises ValueError: naming it and the registered ones.
    """
    try:
        return _SCENARIOS[name]
    except KeyError:
        raise ValueError(f"scenario must be one of {list(_SCENARIOS)}, got {name!r}") from None


def scenario_of(env: gym.Env) -> Scenario:
    """The scenario whose env ``env`` is (or wraps).

    :raises ValueError: naming the env's class when no registered scenario flies it.
    """
    base = unwrapped_armait_env(env)
    for scenario in _SCENARIOS.values():
        if isinstance(base, scenario.env_class):
            return scenario
    raise ValueError(f"no registered scenario flies {type(base).__name__} (scenarios: {list(_SCENARIOS)})")


class TrainingCases(Mapping[str, TrainingCase]):
    """Every registered scenario's training cases by ``Recipe.case``, read at each look-up (a scenario registered
    later is in it)."""

    def _all(self) -> dict[str, TrainingCase]:
        return {name: case for scenario in _SCENARIOS.values() for name, case in scenario.training_cases.items()}

    def __getitem__(self, name: str) -> TrainingCase:
        return self._all()[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._all())

    def __len__(self) -> int:
        return len(self._all())

    def __repr__(self) -> str:
        return f"TrainingCases({list(self)})"


#: The training cases of every registered scenario.
TRAINING_CASES = TrainingCases()
