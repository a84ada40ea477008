"""The evaluation protocol, shared by training, ``armait solve``, ``armait reproduce``, ``armait run`` and
``benchmarks/``: the instance seeds, the figures of a plan (:func:`plan_figures`) and the PyVRP references of the
held-out instances, cached (:func:`pyvrp_references`).

Training rounds draw their instances from seeds below 2^31 - 1 (SB3's seeding of the vec envs). A training run's
validation instances are the seeds from :data:`VALIDATION_SEED` on, and every held-out comparison of the shipped
planners uses the seeds from :data:`HELD_OUT_SEED` on, so the three sets never meet (a run validates on at most 1,000
instances). ``armait run`` and ``armait demo`` compare on :func:`mission_instances`, drawn from the run's own
``--seed`` (from ``seed + 10_000`` on, apart from the seeds a run trained with that seed draws first).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from armait.outputs import write_json
from armait_envs.data_collection import UavDataCollectionEnv
from armait_envs.solvers import PyVrpSolver

VALIDATION_SEED = 2**31
HELD_OUT_SEED = 2**31 + 1000


def held_out_seeds(count: int) -> list[int]:
    """The seeds of the first ``count`` held-out instances."""
    return [HELD_OUT_SEED + k for k in range(count)]


def held_out_instances(env: Any, count: int) -> list[Any]:
    """The first ``count`` held-out instances of ``env`` (its ``sample_instance(seed)``)."""
    return [env.sample_instance(seed=seed) for seed in held_out_seeds(count)]


def validation_instances(env: Any, count: int) -> list[Any]:
    """The first ``count`` validation instances of ``env``."""
    return [env.sample_instance(seed=VALIDATION_SEED + k) for k in range(count)]


def mission_instances(env: Any, count: int, seed: int) -> list[Any]:
    """The ``count`` comparison instances of an ``armait run`` with ``--seed seed``: seeds ``seed + 10_000 + k``."""
    return [env.sample_instance(seed + 10_000 + k) for k in range(count)]


def plan_figures(info: dict[str, Any]) -> dict[str, Any]:
    """The figures every report gives of one data-collection plan, from the episode's final ``info``: energy (Wh),
    route length (m), routes flown, devices left uncollected, invalid actions and the planner's time (s)."""
    return {
        "energy_wh": float(info["energy_wh"]),
        "route_length_m": float(sum(info["route_lengths_m"])),
        "n_routes": sum(1 for route in info["routes"] if route),
        "uncollected": int(info["uncollected"]),
        "invalid_actions": int(info["invalid_actions"]),
        "solve_time_s": float(info["solve_time_s"]),
    }


def plan_routes(info: dict[str, Any]) -> list[list[int]]:
    """The plan an episode flew: per UAV, the 0-based indices (into the instance's ``devices_xy``) of the devices it
    visited, in order; a UAV that stayed on the depot has an empty list."""
    return [[int(device) for device in route] for route in info["routes"]]


def plan_record(instances: list[dict[str, Any]], results: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """``plan.json`` of ``armait run``: every held-out instance (metres, MB) with each planner's routes and figures.

    :param instances: the instances flown
    :param results: per planner, the final ``info`` of each instance
    """
    return {
        "instances": [
            {
                "depot_xy": [float(v) for v in instance["depot_xy"]],
                "devices_xy": [[float(x), float(y)] for x, y in instance["devices_xy"]],
                "data_mb": [float(v) for v in instance["data_mb"]],
                "plans": {
                    name: {**plan_figures(infos[k]), "routes": plan_routes(infos[k])} for name, infos in results.items()
                },
            }
            for k, instance in enumerate(instances)
        ]
    }


def pyvrp_references(
    n_devices: int, count: int, pyvrp_s: float, folder: Path, log: Callable[[str], None] = print
) -> list[dict[str, Any]]:
    """PyVRP's :func:`plan_figures` on the first ``count`` held-out instances of N devices (M = 4), each computed
    once: ``folder/pyvrp_N<n>_<s>s.json`` keeps them, one instance at a time, so a longer list extends a shorter one.

    :param n_devices: N
    :param count: held-out instances
    :param pyvrp_s: PyVRP's search time per instance
    :param folder: where the cache files live
    :param log: receives a line per instance computed
    """
    path = folder / f"pyvrp_N{n_devices}_{pyvrp_s:g}s.json"
    cached = json.loads(path.read_text()) if path.is_file() else []
    env = UavDataCollectionEnv(n_devices=n_devices, n_uavs=4)
    for k, instance in enumerate(held_out_instances(env, count)):
        if k < len(cached):
            continue
        cached.append(plan_figures(PyVrpSolver(pyvrp_s).evaluate(env, instance, seed=0)))
        write_json(path, cached)
        log(f"  pyvrp N={n_devices} instance {k}: {cached[-1]['energy_wh']:.2f} Wh")
    return cached[:count]


class PathRecorder(gym.Wrapper):
    """Keeps the UAV positions of the MEC episode being flown (``info["uav_xy"]`` after reset and every step), for
    the trajectory plots; the baselines see the wrapped env through ``unwrapped`` as before."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.path: list[np.ndarray] | None = None

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self.path = [np.array(info["uav_xy"], dtype=np.float64)]
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.path is not None:
            self.path.append(np.array(info["uav_xy"], dtype=np.float64))
        return obs, reward, terminated, truncated, info

    def take(self, instance: dict[str, np.ndarray]) -> np.ndarray:
        """The recorded path of the episode just flown, (T + 1, M, 2). A baseline that flew its own copy of the env
        (all_local, whose UAVs hover) recorded nothing here, so it gets the start positions."""
        path = np.stack(self.path) if self.path else np.asarray(instance["uav_xy"], dtype=np.float64)[None]
        self.path = None
        return path
