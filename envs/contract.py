"""The contract both armait envs keep, so consumers never need to tell them apart by their attributes.

:class:`ArmaitEnv` is the shared base of ``armait/UavDataCollection-v0`` and ``armait/UavMec-v0``:

- ``sample_instance(seed=None)``: the instance dict that ``reset(seed=seed)`` draws; ``None`` draws from fresh OS
  entropy (a new random instance, the env's own RNG untouched), as ``gymnasium.utils.seeding.np_random(None)`` does.
- ``validate_instance(instance)``: float64 copies of an explicit instance's arrays, or ``ValueError`` naming the key.
- ``reset(options={"instance": ...})``: a mapping plays that instance; ``None`` (or no ``instance`` key) draws one
  from the env's RNG, as ``reset`` without options does. Any other option key raises ``ValueError``.
- ``info``: every step holds ``energy_step_j`` (the energy of that step, J); the step that ends the episode also
  holds ``episode_energy_j`` (the episode's total, J), which equals the sum of the episode's ``energy_step_j``.
- ``render()``: with ``render_mode="rgb_array"`` an (H, W, 3) ``uint8`` array of the current state, ``None`` before
  the first ``reset`` or in any other render mode.
- :meth:`ArmaitEnv.result_row` and :func:`evaluate`: one row of mean figures per planner, with the keys of
  :data:`ROW_KEYS` in both envs plus each env's own columns (:attr:`ArmaitEnv.ROW_COLUMNS`).
"""

from __future__ import annotations

import abc
import statistics
from collections.abc import Callable, Iterable, Mapping
from typing import Any, ClassVar, Protocol

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding

from armait_envs.params import Param, check_keys

#: The option keys ``reset`` accepts in both envs.
OPTION_KEYS = ("instance",)
#: The per-step energy key of every step's ``info`` (J).
STEP_ENERGY_KEY = "energy_step_j"
#: The episode-total energy key of the final ``info`` (J).
EPISODE_ENERGY_KEY = "episode_energy_j"
#: Keys every result row holds, whichever env scored it (the planner's name is under the ``label`` argument).
ROW_KEYS = ("episode_energy_j", "solve_time_s", "episodes")


class Planner(Protocol):
    """Anything that flies one episode of an env on an instance and returns the final ``info`` with
    ``solve_time_s``: the classical baselines (:class:`armait_envs.baselines.Baseline`) and the learned planners."""

    def evaluate(self, env: gym.Env, instance: dict[str, np.ndarray], seed: int | None = None) -> dict[str, Any]:
        """Run one episode of ``env`` on ``instance`` and return its final ``info`` plus ``solve_time_s``."""


class ArmaitEnv(gym.Env, abc.ABC):
    """The shared base of the armait envs: instances, ``reset`` options, ``info`` energy keys, ``render`` and result
    rows (the module docstring lists the contract)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 4}

    #: The scalar constructor parameters (``armait_envs.params.Param``), validated by
    #: ``armait_envs.params.resolve_params``.
    PARAMS: ClassVar[tuple[Param, ...]] = ()
    #: What a plan of this env is: ``"routes"`` (device visits, replayed by ``replay_routes``) or ``"trajectories"``
    #: (per-slot moves). Consumers that draw plans or pick baselines read this, never ``hasattr(env, ...)``.
    PLAN_KIND: ClassVar[str] = ""
    #: The table columns of :meth:`result_row` beyond the name: (row key, header, format).
    ROW_COLUMNS: ClassVar[tuple[tuple[str, str, str], ...]] = ()
    #: The row key and unit of the energy the reports chart.
    ENERGY_COLUMN: ClassVar[tuple[str, str]] = ("episode_energy_j", "J")

    render_mode: str | None
    _instance: dict[str, np.ndarray] | None

    def _check_render_mode(self, render_mode: str | None) -> None:
        """Refuse a render mode the env does not offer (both envs offer ``rgb_array`` only)."""
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")

    # ------------------------------------------------------------------ instances
    def sample_instance(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """The instance that ``reset(seed=seed)`` draws; ``seed=None`` draws a fresh random one from OS entropy
        (the env's own RNG is not advanced).

        :param seed: the seed, or ``None`` for a fresh random instance.
        """
        return self._draw_instance(seeding.np_random(seed)[0])

    @abc.abstractmethod
    def _draw_instance(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """A random instance drawn from ``rng``."""

    @abc.abstractmethod
    def validate_instance(self, instance: Any) -> dict[str, np.ndarray]:
        """Check an explicit instance and return float64 copies of its arrays.

        :raises ValueError: naming the key and the problem.
        """

    def _episode_instance(self, options: Mapping[str, Any] | None) -> dict[str, np.ndarray]:
        """The instance ``reset`` plays: ``options["instance"]`` validated, or, when it is ``None`` or absent, one
        drawn from the env's RNG (seeded by ``reset(seed=...)``).

        :raises ValueError: naming an unknown option key or the faulty instance key.
        """
        options = {} if options is None else options
        check_keys("option", options.keys(), OPTION_KEYS)
        instance = options.get("instance")
        return self._draw_instance(self.np_random) if instance is None else self.validate_instance(instance)

    # ------------------------------------------------------------------ render
    def render(self) -> np.ndarray | None:
        """``rgb_array``: the current state as an (H, W, 3) ``uint8`` image; ``None`` before ``reset`` or in any
        other render mode."""
        if self.render_mode != "rgb_array" or self._instance is None:
            return None
        from armait_envs.plotting import figure_to_rgb

        return figure_to_rgb(self._render_figure())

    @abc.abstractmethod
    def _render_figure(self) -> Any:
        """A matplotlib figure of the current state."""

    # ------------------------------------------------------------------ result rows
    @classmethod
    def result_row(cls, name: str, infos: list[dict[str, Any]], label: str = "planner") -> dict[str, Any]:
        """Mean figures of one planner over episodes (their final ``info`` dicts, each with ``solve_time_s``): the
        :data:`ROW_KEYS` shared by both envs, then this env's :attr:`ROW_COLUMNS`.

        :param name: the planner's name, stored under ``label``.
        :param infos: the final ``info`` of each episode.
        :param label: the row key of the name (``"planner"`` or ``"solver"``).
        :raises ValueError: when ``infos`` is empty.
        """
        if not infos:
            raise ValueError(f"result_row: no episodes for {name!r}")
        row: dict[str, Any] = {
            label: name,
            "episode_energy_j": statistics.mean(float(info[EPISODE_ENERGY_KEY]) for info in infos),
            "solve_time_s": statistics.mean(float(info["solve_time_s"]) for info in infos),
            "episodes": len(infos),
        }
        row.update(cls._own_row(infos))
        return row

    @classmethod
    @abc.abstractmethod
    def _own_row(cls, infos: list[dict[str, Any]]) -> dict[str, Any]:
        """The means of this env's own columns (the keys of :attr:`ROW_COLUMNS`) over final ``info`` dicts."""


def unwrapped_armait_env(env: gym.Env) -> ArmaitEnv:
    """``env.unwrapped``, checked to keep the armait env contract.

    :raises TypeError: for an env that is not an :class:`ArmaitEnv`.
    """
    base = env.unwrapped
    if not isinstance(base, ArmaitEnv):
        raise TypeError(f"expected an armait env (armait_envs.contract.ArmaitEnv), got {type(base).__name__}")
    return base


def evaluate(
    planner: Planner,
    env: gym.Env,
    instances: Iterable[dict[str, np.ndarray]],
    name: str,
    seed: int | None = None,
    label: str = "planner",
    on_episode: Callable[[int, dict[str, Any]], None] | None = None,
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Fly ``planner`` on every instance, scored by ``env``; return its result row and the final ``info`` of each
    episode. The one scoring path of both envs.

    :param planner: anything with ``evaluate(env, instance, seed)`` (:class:`Planner`).
    :param env: the armait env (or a wrapper of one) that scores the episodes.
    :param instances: the instances, each as ``env.sample_instance`` returns them.
    :param name: the planner's name in the row.
    :param seed: passed to every episode.
    :param label: the row key of the name.
    :param on_episode: called with (instance index, final info) after each episode, e.g. for progress.
    """
    base = unwrapped_armait_env(env)
    infos = []
    for k, instance in enumerate(instances):
        infos.append(planner.evaluate(env, instance, seed=seed))
        if on_episode is not None:
            on_episode(k, infos[-1])
    return base.result_row(name, infos, label=label), infos
