"""Move choice over ``armait/UavMec-v0``: the action space of the learned MEC planner.

The MEC env takes every UAV's continuous (heading, distance) at once. A construction policy learns faster when it
picks one of a few candidate end points per UAV, one UAV after the other, and sees what each candidate would save
(the AM/POMO recipe of Case 2 applied to trajectories). :class:`MecMoveChoice` wraps the env that way:

- each slot takes ``passes`` x ``n_uavs`` decisions; decision j picks UAV j's end point among hovering and
  ``n_headings`` evenly spaced headings at each distance of ``distance_fractions`` x d_max (those that leave the area
  are masked); a second pass lets every UAV revise its choice knowing all the others';
- after the last UAV of a slot, the wrapped env flies all UAVs straight to their end points (one ``step``) and its
  reward is returned; the other decisions return 0, so an episode's return is the wrapped episode's;
- the observation is a token ``Dict`` (docs/conventions.md) that ``MaitPolicy`` reads with its pointer head: one
  node per candidate, one agent token for the deciding UAV.

Candidate features (``nodes``), all computed by the wrapped env's own model:

====  ==========================================================================================================
0-1   end point / area size
2-3   move (dx, dy) / d_max
4     saving: the coming slot's UE energy with this UAV hovering minus with it at the end point
      (:meth:`armait_envs.mec.UavMecEnv.price_positions`: the other UAVs at their latest end points this slot, or where
      they are if they have not chosen yet), in units of ``energy_unit`` (five mean local task energies)
5     saving minus the best saving among the valid candidates (0 for the best)
6     UEs within R^max of the end point / the mean count of a disc
7     UEs within R^max + d^max of the end point / the mean count of that disc
8     distance from the end point to the nearest other UAV (end point if decided, else position) / (2 R^max),
      at most 2
9     local energy of the coming slot's tasks within R^max of the end point, in ``energy_unit``
====  ==========================================================================================================

``uavs`` is (1, 4): the deciding UAV's position / area, the decision's turn in its slot / (passes x M) and the
slot / T; ``step`` counts decisions.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from scipy.spatial.distance import cdist

from armait_envs.baselines import Baseline
from armait_envs.mec import UavMecEnv
from armait_envs.mec_baselines import GreedyMove, heading_offsets, move_toward, slot_local_energy

N_CANDIDATE_FEATURES = 10
DISTANCE_CAP = 2.0
STARTS = ("hover", "greedy_move")
SAVING_TOLERANCE = 1e-6
"""Savings below this fraction of ``energy_unit`` (a millijoule at the defaults) count as none."""


class MecMoveChoice(gym.Wrapper):
    """One discrete end-point choice per UAV and slot over a :class:`~armait_envs.mec.UavMecEnv` (module docstring).

    :param env: the MEC env (or a wrapper of one).
    :param n_headings: headings per distance.
    :param distance_fractions: move lengths as fractions of d_max, each in (0, 1].
    :param passes: rounds of decisions per slot (1: each UAV decides once, in index order).
    :param start: where the UAVs that have not decided yet stand when a choice is priced: ``"hover"`` (where they
        are) or ``"greedy_move"`` (the end points :class:`~armait_envs.mec_baselines.GreedyMove` would fly them to), so
        each decision improves on the greedy plan one UAV at a time.
    """

    def __init__(
        self,
        env: gym.Env,
        n_headings: int = 16,
        distance_fractions: tuple[float, ...] = (0.5, 1.0),
        passes: int = 1,
        start: str = "hover",
    ) -> None:
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, UavMecEnv):
            raise ValueError(f"MecMoveChoice wraps a UavMecEnv, got {type(base).__name__}")
        if isinstance(n_headings, bool) or not isinstance(n_headings, int) or n_headings < 1:
            raise ValueError(f"n_headings must be an int >= 1, got {n_headings!r}")
        fractions = tuple(float(f) for f in distance_fractions)
        if not fractions or any(not 0.0 < f <= 1.0 for f in fractions):
            raise ValueError(f"distance_fractions must be non-empty, each in (0, 1], got {distance_fractions!r}")
        if isinstance(passes, bool) or not isinstance(passes, int) or passes < 1:
            raise ValueError(f"passes must be an int >= 1, got {passes!r}")
        if start not in STARTS:
            raise ValueError(f"start must be one of {STARTS}, got {start!r}")
        self.start = start
        self._greedy = GreedyMove()
        self.base: UavMecEnv = base
        self.passes = passes
        self.turns = passes * base.n_uavs
        self.n_headings, self.distance_fractions = n_headings, fractions
        self.offsets = heading_offsets(n_headings, fractions, base.d_max)
        self.n_candidates = len(self.offsets)
        self.n_decisions = base.n_slots * self.turns
        self.action_space = spaces.Discrete(self.n_candidates)
        self.observation_space = spaces.Dict(
            {
                "nodes": spaces.Box(-np.inf, np.inf, shape=(self.n_candidates, N_CANDIDATE_FEATURES), dtype=np.float32),
                "node_mask": spaces.Box(0.0, 1.0, shape=(self.n_candidates,), dtype=np.float32),
                "uavs": spaces.Box(0.0, 1.0, shape=(1, 4), dtype=np.float32),
                "action_mask": spaces.Box(0.0, 1.0, shape=(1, self.n_candidates), dtype=np.float32),
                "step": spaces.Box(0.0, float(self.n_decisions), shape=(1,), dtype=np.float32),
            }
        )
        self.energy_unit = 5.0 * base.mean_local_energy or 1.0
        radius, reach = base.coverage_radius, base.coverage_radius + base.d_max
        density = base.n_ues / float(np.prod(base.area))
        self._mean_count = (max(density * np.pi * radius**2, 1e-9), max(density * np.pi * reach**2, 1e-9))
        self._turn = 0
        self._ends = np.zeros((base.n_uavs, 2))
        self._ue_xy = np.zeros((0, 2))

    @property
    def max_episode_length(self) -> int:
        """Decisions per episode (``n_slots`` x ``passes`` x ``n_uavs``), the T-GRPO horizon."""
        return self.n_decisions

    @property
    def deciding_uav(self) -> int:
        """The UAV whose end point the next action sets."""
        return self._turn % self.base.n_uavs

    def candidate_ends(self) -> tuple[np.ndarray, np.ndarray]:
        """The deciding UAV's candidate end points (K, 2) in metres and which of them lie inside the area."""
        ends = self.base.uav_xy[self.deciding_uav] + self.offsets
        inside = np.all((ends >= 0.0) & (ends <= self.base.area), axis=1)
        return ends, inside

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        _, info = self.env.reset(seed=seed, options=options)
        self._ue_xy = self.base.instance["ue_xy"]
        if self.start == "greedy_move":
            self._greedy.reset(self.base)
        self._turn, self._ends = 0, self._slot_start_ends()
        self._slot_energy = slot_local_energy(self.base, self.base.instance["task_cycles"])
        return self._observation(), info

    def _slot_start_ends(self) -> np.ndarray:
        """The end points the UAVs hold before anyone decides: where they are, or where ``greedy_move`` flies them."""
        if self.start == "hover" or self.base.slot >= self.base.n_slots:
            return self.base.uav_xy
        uav_xy = self.base.uav_xy
        heading, distance = move_toward(uav_xy, self._greedy.targets(self.base), self.base.d_max).astype(float).T
        return np.clip(uav_xy + distance[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=1), 0, None)

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        choice = int(np.asarray(action).reshape(-1)[0])
        ends, inside = self.candidate_ends()
        if not 0 <= choice < self.n_candidates or not inside[choice]:
            valid = np.flatnonzero(inside).tolist()
            raise ValueError(f"action {choice} is not a valid candidate of UAV {self.deciding_uav} (valid: {valid})")
        self._ends[self.deciding_uav] = ends[choice]
        self._turn += 1
        if self._turn < self.turns:
            return self._observation(), 0.0, False, False, {"energy_step_j": 0.0}
        moves = move_toward(self.base.uav_xy, self._ends, self.base.d_max)
        _, reward, terminated, truncated, info = self.env.step(moves)
        self._turn, self._ends = 0, self._slot_start_ends()
        return self._observation(), float(reward), terminated, truncated, info

    def _observation(self) -> dict[str, np.ndarray]:
        base, j = self.base, self.deciding_uav
        nodes = np.zeros((self.n_candidates, N_CANDIDATE_FEATURES), dtype=np.float32)
        ends, inside = self.candidate_ends()
        if base.slot < base.n_slots:
            positions = self._ends.copy()
            positions[j] = base.uav_xy[j]  # in a later pass, j's earlier choice is what it may revise
            saving = np.zeros(self.n_candidates)
            hover = base.price_positions(positions)
            for k in np.flatnonzero(inside):
                positions[j] = ends[k]
                saving[k] = hover - base.price_positions(positions)
            # Moves that change no assignment differ only in the upload energies (about 1e-4 J per task): ties, so
            # the expert keeps hovering rather than chase them.
            saving[np.abs(saving) <= SAVING_TOLERANCE * self.energy_unit] = 0.0
            others = np.delete(self._ends, j, axis=0)
            distance = cdist(ends, self._ue_xy)
            coming = self._slot_energy[base.slot]
            nodes[:, 0:2] = ends / base.area
            nodes[:, 2:4] = self.offsets / base.d_max
            nodes[:, 4] = saving / self.energy_unit
            nodes[:, 5] = (saving - saving[inside].max()) / self.energy_unit
            nodes[:, 6] = (distance <= base.coverage_radius).sum(axis=1) / self._mean_count[0]
            nodes[:, 7] = (distance <= base.coverage_radius + base.d_max).sum(axis=1) / self._mean_count[1]
            if len(others):
                nodes[:, 8] = np.minimum(cdist(ends, others).min(axis=1) / (2 * base.coverage_radius), DISTANCE_CAP)
            else:
                nodes[:, 8] = DISTANCE_CAP
            nodes[:, 9] = ((distance <= base.coverage_radius) @ coming) / self.energy_unit
            nodes[~inside] = 0.0
        uav = np.array(
            [[*(base.uav_xy[j] / base.area), self._turn / self.turns, base.slot / base.n_slots]], dtype=np.float32
        ).clip(0.0, 1.0)
        return {
            "nodes": nodes,
            "node_mask": np.ones(self.n_candidates, dtype=np.float32),
            "uavs": uav,
            "action_mask": inside[None, :].astype(np.float32),
            "step": np.array([base.slot * self.turns + self._turn], dtype=np.float32),
        }


def best_saving_choice(obs: dict[str, np.ndarray]) -> int:
    """The one-step pricing expert: the valid candidate whose move saves the most of the coming slot's energy
    (feature 4; ties go to the lower index, hovering first)."""
    saving = np.where(obs["action_mask"][0] > 0.5, obs["nodes"][:, 4], -np.inf)
    return int(np.argmax(saving))


class OneStepPricing(Baseline):
    """The pricing expert as a baseline: every UAV in turn takes the candidate move that saves the most of the coming
    slot's energy under the env's own model (:func:`best_saving_choice`). It is what the learned planner starts from
    (behaviour cloning), so it is the bar that training must clear, besides ``greedy_move``.

    :param n_headings: headings per distance (``MecMoveChoice``).
    :param distance_fractions: move lengths as fractions of d_max (``MecMoveChoice``).
    :param passes: rounds of decisions per slot (``MecMoveChoice``).
    """

    name = "one_step_pricing"

    def __init__(
        self, n_headings: int = 16, distance_fractions: tuple[float, ...] = (0.5, 1.0), passes: int = 1
    ) -> None:
        self.move_kwargs = {"n_headings": n_headings, "distance_fractions": tuple(distance_fractions), "passes": passes}

    def evaluate(self, env: gym.Env, instance: dict[str, np.ndarray], seed: int | None = None) -> dict[str, Any]:
        return fly_choices(MecMoveChoice(env, **self.move_kwargs), instance, best_saving_choice, seed)


def fly_choices(
    moves: MecMoveChoice,
    instance: dict[str, np.ndarray],
    choose: Callable[[dict[str, np.ndarray]], int],
    seed: int | None = None,
) -> dict[str, Any]:
    """One episode of ``moves`` on ``instance`` with ``choose(obs)`` deciding; the final ``info`` plus
    ``solve_time_s`` (the decisions' wall time, pricing included), as every baseline returns."""
    obs, info = moves.reset(seed=seed, options={"instance": instance})
    start = time.perf_counter()
    done = False
    while not done:
        obs, _, terminated, truncated, info = moves.step(choose(obs))
        done = terminated or truncated
    info = dict(info)
    info["solve_time_s"] = time.perf_counter() - start
    return info
