"""One interface for the classical baselines of both case studies (RL4CO style: env, policy and solver kept apart).

A baseline never computes energy itself: it produces a plan, and the environment scores it, so the env stays the
single source of truth for energy and feasibility.

- :class:`RouteSolver` (discrete env): maps an instance to one route per UAV, replayed through the env.
- :class:`PolicyBaseline` (continuous env): maps each observation to an action, rolled out through the env.
"""

from __future__ import annotations

import abc
import time
from typing import Any

import gymnasium as gym
import numpy as np


def check_route_env(name: str, env: Any) -> None:
    """Refuse an env whose plans are not routes before a route solver reads it (the MEC env's instance has no
    ``data_mb``, which used to surface as a bare ``KeyError`` deep in the solver).

    :param name: the solver's name, for the message
    :param env: the env (or a wrapper of one) handed to ``evaluate`` or ``solve``
    :raises ValueError: naming the solver and the env's class
    """
    base = getattr(env, "unwrapped", env)
    kind = getattr(base, "PLAN_KIND", None)
    if kind != "routes":
        flies = f"plans {kind}" if kind else "is no armait env"
        raise ValueError(
            f"{name} plans routes for the data-collection env (armait/UavDataCollection-v0); env "
            f"{type(base).__name__} {flies}"
        )


class Baseline(abc.ABC):
    """A classical planner scored by rolling it out in an environment.

    :param name: short name used in benchmark tables.
    """

    name: str = "baseline"

    @abc.abstractmethod
    def evaluate(self, env: gym.Env, instance: dict[str, np.ndarray], seed: int | None = None) -> dict[str, Any]:
        """Run one episode of ``env`` on ``instance`` and return the final ``info`` plus ``solve_time_s``."""


class RouteSolver(Baseline):
    """A solver that plans complete routes (lists of device indices, one per UAV) before flying them."""

    @abc.abstractmethod
    def solve(self, instance: dict[str, np.ndarray], env: gym.Env, seed: int | None = None) -> list[list[int]]:
        """Return one route per UAV: device indices in visiting order, depot excluded at both ends.

        :param instance: ``depot_xy`` (2,), ``devices_xy`` (N, 2) in metres, ``data_mb`` (N,).
        :param env: the environment whose physical constants the routes must respect (read, never stepped).
        :param seed: seed for randomised solvers.
        """

    def evaluate(self, env: gym.Env, instance: dict[str, np.ndarray], seed: int | None = None) -> dict[str, Any]:
        check_route_env(self.name, env)
        start = time.perf_counter()
        routes = self.solve(instance, env.unwrapped, seed=seed)
        solve_time = time.perf_counter() - start
        info = env.unwrapped.replay_routes(routes, instance=instance, seed=seed)
        info["solve_time_s"] = solve_time
        return info


class PolicyBaseline(Baseline):
    """A baseline that acts step by step from the observation (and may read the unwrapped env's state)."""

    def reset(self, env: gym.Env, seed: int | None = None) -> None:  # noqa: B027 - optional hook
        """Called once after ``env.reset``; stateful baselines plan here."""

    @abc.abstractmethod
    def act(self, obs: dict[str, np.ndarray], env: gym.Env) -> np.ndarray:
        """Return the action for ``obs``."""

    def evaluate(self, env: gym.Env, instance: dict[str, np.ndarray], seed: int | None = None) -> dict[str, Any]:
        obs, info = env.reset(seed=seed, options={"instance": instance})
        start = time.perf_counter()
        self.reset(env.unwrapped, seed=seed)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(self.act(obs, env.unwrapped))
            done = terminated or truncated
        info = dict(info)
        info["solve_time_s"] = time.perf_counter() - start
        return info
