"""A third scenario, added as docs/extending.md says: one UAV patrols the beacons of a square, visiting each once and
flying back to its depot, for the least energy (a travelling-salesman tour). This module is the whole scenario: its
env, its mission words and its :class:`armait.scenarios.Scenario`, registered when it is imported.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from armait.pipeline import TrainedPlanner
from armait.scenarios import LEARNED, Scenario, register_scenario
from armait.solve import InputError, write_results
from armait.solve_mec import parse_seeds
from armait_envs.baselines import Baseline, PolicyBaseline
from armait_envs.contract import EPISODE_ENERGY_KEY, STEP_ENERGY_KEY, ArmaitEnv
from armait_rag.scenarios import MissionScenario
from sb3_tgrpo import TGRPO

ENV_ID = "armait-toy/Patrol-v0"


class PatrolEnv(ArmaitEnv):
    """One UAV, ``n_beacons`` beacons uniform in an ``area_m`` square, a depot among them. An action is the next stop:
    0 flies back to the depot (allowed once every beacon is visited) and ends the episode, ``i + 1`` flies to beacon
    ``i`` (allowed while it is unvisited). Flying costs :attr:`J_PER_M` joules a metre; the reward is minus the
    step's energy in kJ.

    :param n_beacons: the beacons N.
    :param area_m: the side of the square (m).
    """

    N_STATIC_NODE_FEATURES = 2  # a beacon's position; its visited flag changes
    J_PER_M = 100.0
    ROW_COLUMNS = (
        ("energy_j", "energy (J)", "{:.0f}"),
        ("tour_m", "tour (m)", "{:.1f}"),
        ("solve_time_s", "time (s)", "{:.3f}"),
    )
    ENERGY_COLUMN = ("energy_j", "J")

    def __init__(self, n_beacons: int = 6, area_m: float = 500.0, render_mode: str | None = None) -> None:
        if isinstance(n_beacons, bool) or not isinstance(n_beacons, int) or not 2 <= n_beacons <= 50:
            raise ValueError(f"n_beacons must be an integer in [2, 50], got {n_beacons!r}")
        if isinstance(area_m, bool) or not isinstance(area_m, (int, float)) or not 1.0 <= area_m <= 1e5:
            raise ValueError(f"area_m must be a number in [1, 1e5], got {area_m!r}")
        self._check_render_mode(render_mode)
        self.render_mode = render_mode
        self.n_beacons, self.area_m = n_beacons, float(area_m)
        #: T-GRPO's horizon: every beacon, then the depot
        self.max_episode_length = n_beacons + 1
        self.observation_space = spaces.Dict(
            {
                "nodes": spaces.Box(0.0, 1.0, (n_beacons, 3), np.float32),
                "node_mask": spaces.Box(0.0, 1.0, (n_beacons,), np.float32),
                "uavs": spaces.Box(0.0, 1.0, (1, 2), np.float32),
                "depot": spaces.Box(0.0, 1.0, (2,), np.float32),
                "action_mask": spaces.Box(0.0, 1.0, (1, n_beacons + 1), np.float32),
            }
        )
        self.action_space = spaces.Discrete(n_beacons + 1)
        self._instance = None

    def _draw_instance(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        return {
            "depot_xy": rng.uniform(0.0, self.area_m, 2),
            "beacons_xy": rng.uniform(0.0, self.area_m, (self.n_beacons, 2)),
        }

    def validate_instance(self, instance: Any) -> dict[str, np.ndarray]:
        shapes = {"depot_xy": (2,), "beacons_xy": (self.n_beacons, 2)}
        if not isinstance(instance, dict) or set(instance) != set(shapes):
            raise ValueError(f"instance must be a mapping with the keys {sorted(shapes)}")
        arrays = {key: np.array(instance[key], dtype=np.float64) for key in shapes}
        for key, shape in shapes.items():
            if arrays[key].shape != shape or not np.all((arrays[key] >= 0) & (arrays[key] <= self.area_m)):
                raise ValueError(f"instance[{key!r}] must have shape {shape} and lie in [0, {self.area_m:g}] m")
        return arrays

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        self._instance = self._episode_instance(options)
        self.position = self._instance["depot_xy"].copy()
        self.visited = np.zeros(self.n_beacons, dtype=bool)
        self.tour_m = 0.0
        return self._observation(), {}

    def action_masks(self) -> np.ndarray:
        """Which stops may come next: the unvisited beacons, or the depot once every beacon is visited."""
        return np.concatenate([[self.visited.all()], ~self.visited])

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict[str, Any]]:
        stop = int(action)
        if not self.action_masks()[stop]:
            raise ValueError(f"stop {stop} is not allowed now (action_mask {self.action_masks().astype(int)})")
        target = self._instance["depot_xy"] if stop == 0 else self._instance["beacons_xy"][stop - 1]
        metres = float(np.hypot(*(target - self.position)))
        self.position = target.copy()
        self.tour_m += metres
        if stop:
            self.visited[stop - 1] = True
        energy = metres * self.J_PER_M
        info: dict[str, Any] = {STEP_ENERGY_KEY: energy}
        if stop == 0:
            info.update({EPISODE_ENERGY_KEY: self.tour_m * self.J_PER_M, "tour_m": self.tour_m})
        return self._observation(), -energy / 1000.0, stop == 0, False, info

    def _observation(self) -> dict[str, np.ndarray]:
        scale = self.area_m
        nodes = np.column_stack([self._instance["beacons_xy"] / scale, self.visited])
        return {
            "nodes": nodes.astype(np.float32),
            "node_mask": np.ones(self.n_beacons, dtype=np.float32),
            "uavs": (self.position / scale).astype(np.float32)[None],
            "depot": (self._instance["depot_xy"] / scale).astype(np.float32),
            "action_mask": self.action_masks().astype(np.float32)[None],
        }

    def _render_figure(self) -> Any:
        from matplotlib.figure import Figure

        figure = Figure(figsize=(3, 3))
        axis = figure.add_subplot()
        axis.scatter(*self._instance["beacons_xy"].T, c=self.visited, cmap="coolwarm")
        axis.plot(*self._instance["depot_xy"], "ks")
        return figure

    @classmethod
    def _own_row(cls, infos: list[dict[str, Any]]) -> dict[str, Any]:
        return {
            "energy_j": float(np.mean([info[EPISODE_ENERGY_KEY] for info in infos])),
            "tour_m": float(np.mean([info["tour_m"] for info in infos])),
        }


class NearestBeacon(PolicyBaseline):
    """The nearest unvisited beacon next, then the depot."""

    name = "nearest"

    def act(self, obs: dict[str, np.ndarray], env: gym.Env) -> int:
        allowed = env.action_masks()
        if allowed[0]:
            return 0
        distances = np.hypot(*(env.unwrapped._instance["beacons_xy"] - env.unwrapped.position).T)
        return int(np.argmin(np.where(allowed[1:], distances, np.inf))) + 1


class InOrder(PolicyBaseline):
    """The beacons in the order the instance lists them, then the depot."""

    name = "in-order"

    def act(self, obs: dict[str, np.ndarray], env: gym.Env) -> int:
        allowed = env.action_masks()
        return 0 if allowed[0] else int(np.argmax(allowed[1:])) + 1


class PatrolScenario(Scenario):
    """The patrol scenario: its env, mission words, baselines and ``armait solve`` body."""

    mission = MissionScenario(
        name="patrol",
        cue=r"\b(?:patrol\w*|beacons?)\b",
        description="one UAV patrols a set of beacons, visiting each once, and flies back to its depot",
        node_noun="beacons",
        task="patrolling {nodes} beacons",
        search_words="beacon patrol",
    )
    env_id = ENV_ID
    env_class = PatrolEnv

    def baselines(self, time_limit: float) -> dict[str, Baseline]:
        return {"nearest": NearestBeacon(), "in-order": InOrder()}

    def solve(self, args: argparse.Namespace) -> int:
        """``armait solve --scenario patrol --seeds S1,... --json OUT [--checkpoint MODEL.zip]``: the baselines (and
        the learned tour) on the instances of the seeds, one row per (seed, planner)."""
        if args.seeds is None or args.json is None:
            raise InputError("--scenario patrol needs --seeds S1,S2,... and --json OUT.json")
        env = self.make_env({})
        planners = self.baselines(args.time_limit)
        if args.checkpoint is not None:
            planners = {LEARNED: TrainedPlanner(TGRPO.load(args.checkpoint, device="cpu")), **planners}
        rows = []
        for seed in parse_seeds(args.seeds):
            instance = env.sample_instance(seed)
            for name, planner in planners.items():
                info = planner.evaluate(env, instance, seed=seed)
                rows.append({"seed": seed, "planner": name, "energy_j": info[EPISODE_ENERGY_KEY]})
        return write_results(Path(args.json), {"scenario": self.name, "results": rows})


SCENARIO = register_scenario(PatrolScenario())
gym.register(ENV_ID, entry_point=PatrolEnv)
