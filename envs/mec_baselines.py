"""Classical baselines for ``armait/UavMec-v0``, each a :class:`~armait_envs.baselines.PolicyBaseline` scored by the
env.

- :class:`AllLocal`: no offloading at all (the TMC paper's Local Execution): the energy upper bound.
- :class:`Hover`: every UAV hovers where it took off.
- :class:`RandomMoves`: uniform random heading and distance every slot (the paper's Random Moving).
- :class:`KMeansHover`: fly straight to the centres of an energy-weighted k-means of the UEs, then hover.
- :class:`GreedyMove`: every slot, each UAV in turn moves to the reachable point that covers the most
  unclaimed local energy it could actually serve (V^max, f^max); with nothing in reach it heads for the
  densest unclaimed high-energy region.

All but :class:`AllLocal` use the env's own association solver (Algorithm 3 by default), as in the paper.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist
from sklearn.cluster import KMeans

from armait_envs.baselines import PolicyBaseline
from armait_envs.mec_model import local_energy


def move_toward(uav_xy: np.ndarray, targets: np.ndarray, d_max: float) -> np.ndarray:
    """The action flying each UAV straight toward its target, at most ``d_max`` per slot (float32, env units)."""
    delta = targets - uav_xy
    action = np.empty_like(uav_xy)
    action[:, 0] = np.arctan2(delta[:, 1], delta[:, 0])
    action[:, 1] = np.minimum(np.hypot(delta[:, 0], delta[:, 1]), d_max)
    return action.astype(np.float32)


def heading_offsets(n_headings: int, distance_fractions: tuple[float, ...], scale: float) -> np.ndarray:
    """Hovering, then ``n_headings`` evenly spaced headings from -pi at each distance: (1 + n_headings x
    len(distance_fractions), 2) offsets of length ``fraction x scale``, the candidate moves of the per-slot searches.

    :param n_headings: headings per distance
    :param distance_fractions: move lengths as fractions of ``scale``
    :param scale: the length of a fraction of 1 (d^max in metres; 1 for displacement actions, armait_envs.mec_actions)
    """
    headings = np.linspace(-np.pi, np.pi, n_headings, endpoint=False)
    unit = np.stack([np.cos(headings), np.sin(headings)], axis=1)
    return np.concatenate([np.zeros((1, 2))] + [fraction * scale * unit for fraction in distance_fractions])


def slot_local_energy(env: gym.Env, cycles: np.ndarray) -> np.ndarray:
    """E^L of the given task demands under the env's constants (eqs. 19, 28)."""
    return local_energy(cycles, env.kappa, env.t_max, env.cpu_exponent)


class Hover(PolicyBaseline):
    """Every UAV hovers where it took off (distance 0 every slot): what a policy that learned nothing about moving
    would do, and the floor a trained policy must beat."""

    name = "hover"

    def act(self, obs: dict[str, np.ndarray], env: gym.Env) -> np.ndarray:
        return np.zeros(env.action_space.shape, dtype=np.float32)


class AllLocal(Hover):
    """Every task runs on its UE: scores the instance with the env's ``matching="local"`` variant, UAVs hovering."""

    name = "all_local"

    def evaluate(self, env: gym.Env, instance: dict[str, np.ndarray], seed: int | None = None) -> dict[str, Any]:
        base = env.unwrapped
        local_env = type(base)(**{**base.config, "matching": "local"})
        return super().evaluate(local_env, instance, seed=seed)


class RandomMoves(PolicyBaseline):
    """Uniform random heading in [-pi, pi] and distance in [0, d_max] for every UAV, seeded at ``reset``."""

    name = "random_moves"

    def __init__(self) -> None:
        self._rng = np.random.default_rng(0)

    def reset(self, env: gym.Env, seed: int | None = None) -> None:
        self._rng = np.random.default_rng(seed)

    def act(self, obs: dict[str, np.ndarray], env: gym.Env) -> np.ndarray:
        low, high = env.action_space.low, env.action_space.high
        return self._rng.uniform(low, high).astype(np.float32)


class KMeansHover(PolicyBaseline):
    """Static hover over the k-means centres of the UEs, weighted by each UE's mean local energy.

    The weight of UE i is the mean E^L of its tasks over the episode's trace (the instance is known at reset, as a
    route solver knows its instance). With i.i.d. tasks the weights are nearly uniform; they matter for instances
    whose UEs differ. UAVs are paired with centres to minimise the total flight distance, fly straight there at
    d_max per slot (a straight line inside the convex area never leaves it) and hover.

    :param n_init: k-means restarts (scikit-learn ``KMeans(n_init=...)``).
    """

    name = "kmeans_hover"

    def __init__(self, n_init: int = 10) -> None:
        if n_init < 1:
            raise ValueError(f"n_init must be >= 1, got {n_init!r}")
        self.n_init = n_init
        self.targets: np.ndarray | None = None

    def reset(self, env: gym.Env, seed: int | None = None) -> None:
        instance = env.instance
        weights = slot_local_energy(env, instance["task_cycles"]).mean(axis=0)
        if weights.sum() <= 0.0:
            weights = np.ones_like(weights)
        uav_xy = env.uav_xy
        n_clusters = min(env.n_uavs, env.n_ues)
        kmeans = KMeans(n_clusters=n_clusters, n_init=self.n_init, random_state=0 if seed is None else seed)
        centres = kmeans.fit(instance["ue_xy"], sample_weight=weights).cluster_centers_
        uav_rows, centre_cols = linear_sum_assignment(cdist(uav_xy, centres))
        # UAVs left without a centre (more UAVs than UEs) hover where they took off.
        self.targets = uav_xy.copy()
        self.targets[uav_rows] = centres[centre_cols]

    def act(self, obs: dict[str, np.ndarray], env: gym.Env) -> np.ndarray:
        if self.targets is None:
            raise RuntimeError("KMeansHover.act: call reset(env) first")
        return move_toward(env.uav_xy, self.targets, env.d_max)


class GreedyMove(PolicyBaseline):
    """Per-slot greedy: each UAV in turn takes the reachable move covering the most unclaimed, servable energy.

    Candidate end points are hovering plus ``n_headings`` evenly spaced headings at each distance in
    ``distance_fractions`` x d_max, kept inside the area. The value of an end point is the local energy of the
    coming slot's tasks (the ones in the observation) of the UEs it would cover and that are not claimed by an
    earlier UAV, counting the largest tasks first until V^max or f^max (at the lower-bound share F / T^max) is
    reached.
    The served UEs become claimed. If no end point covers anything, the UAV flies d_max toward the UE whose
    R^max-disc holds the most unclaimed energy, and claims that disc (it hovers when nothing is left).

    :param n_headings: number of headings tried per distance.
    :param distance_fractions: tried distances as fractions of d_max.
    """

    name = "greedy_move"

    def __init__(self, n_headings: int = 16, distance_fractions: tuple[float, ...] = (0.5, 1.0)) -> None:
        if n_headings < 1:
            raise ValueError(f"n_headings must be >= 1, got {n_headings!r}")
        if not distance_fractions or any(not 0.0 < f <= 1.0 for f in distance_fractions):
            raise ValueError(f"distance_fractions must be non-empty, each in (0, 1], got {distance_fractions!r}")
        self.n_headings = n_headings
        self.distance_fractions = tuple(distance_fractions)
        self._ue_xy: np.ndarray | None = None

    def reset(self, env: gym.Env, seed: int | None = None) -> None:
        instance = env.instance
        self._ue_xy = instance["ue_xy"]
        self._cycles = instance["task_cycles"]
        self._ue_discs = cdist(self._ue_xy, self._ue_xy) <= env.coverage_radius
        self._offsets = heading_offsets(self.n_headings, self.distance_fractions, env.d_max)

    def act(self, obs: dict[str, np.ndarray], env: gym.Env) -> np.ndarray:
        return move_toward(env.uav_xy, self.targets(env), env.d_max)

    def targets(self, env: gym.Env) -> np.ndarray:
        """Where each UAV heads this slot (M, 2), in metres; a fallback target may lie beyond d_max."""
        if self._ue_xy is None:
            raise RuntimeError("GreedyMove.act: call reset(env) first")
        cycles = self._cycles[env.slot]
        weight = slot_local_energy(env, cycles)
        order = np.argsort(-weight, kind="stable")
        weight_sorted, cpu_sorted = weight[order], cycles[order] / env.t_max
        ue_sorted = self._ue_xy[order]
        unclaimed = np.ones(env.n_ues, dtype=bool)
        uav_xy = env.uav_xy
        targets = uav_xy.copy()
        for j in range(env.n_uavs):
            ends = uav_xy[j] + self._offsets
            ends = ends[np.all((ends >= 0.0) & (ends <= env.area), axis=1)]
            cover = (cdist(ends, ue_sorted) <= env.coverage_radius) & unclaimed[order]
            # Largest tasks first, until the running count or CPU load no longer fits one UAV.
            served = (
                cover & (np.cumsum(cover, axis=1) <= env.v_max) & (np.cumsum(cover * cpu_sorted, axis=1) <= env.f_max)
            )
            value = served @ weight_sorted
            best = int(np.argmax(value))
            if value[best] > 0.0:
                targets[j] = ends[best]
                unclaimed[order[served[best]]] = False
                continue
            disc_value = self._ue_discs @ (weight * unclaimed)
            densest = int(np.argmax(disc_value))
            if disc_value[densest] > 0.0:  # otherwise nothing is left to serve: hover
                targets[j] = self._ue_xy[densest]
                unclaimed &= ~self._ue_discs[densest]
        return targets


MEC_BASELINES: dict[str, Callable[[], PolicyBaseline]] = {
    AllLocal.name: AllLocal,
    Hover.name: Hover,
    RandomMoves.name: RandomMoves,
    KMeansHover.name: KMeansHover,
    GreedyMove.name: GreedyMove,
}
"""The MEC env's classical baselines by table name; ``benchmarks/classical.py`` builds each with no arguments."""
