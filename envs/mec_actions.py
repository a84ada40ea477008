"""Displacement actions for ``armait/UavMec-v0``: the paper's per-UAV heading and distance, parametrised so that zero
hovers and no move can leave the area.

The env's own action is polar, ``(phi_j, d_j)`` with ``phi in [-pi, pi]`` and ``d in [0, d^max]`` (eqs. 5-6). A
tanh-Gaussian head whose mean starts at zero lands in the middle of that box, heading 0 and ``d^max / 2``: every UAV
flies east and parks on the boundary. Here a policy acts with ``a_j = (u, v)`` in ``[-1, 1]^2`` instead:

- the displacement is ``Delta_j = d^max a_j`` with ``a_j`` first scaled into the unit disc (``a / max(1, ||a||)``),
  so ``phi_j = atan2(v, u)`` and ``d_j = d^max min(1, ||a_j||)``: eqs. (5)-(6) apply unchanged, and ``a = 0`` hovers;
- the geofence: a displacement that would cross the area's edge (eqs. 7-8) is shortened along its heading to the
  edge, ``d_j = s d_j`` with the largest ``s in [0, 1]`` that keeps the UAV inside. The UAV flies, and pays
  propulsion energy (eqs. 9, 51-52) for, the shortened distance only, so leaving the area is impossible by
  construction and eq. (40)'s penalty p is never charged. ``info["boundary_stops"]`` counts the shortened moves.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


def displacement_moves(
    action: np.ndarray, uav_xy: np.ndarray, d_max: float, area: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The env's polar action for displacement actions, geofenced (see the module docstring).

    :param action: (..., M, 2) displacements in [-1, 1] (clipped to it)
    :param uav_xy: (..., M, 2) UAV positions in metres, inside the area
    :param d_max: d^max, metres per slot
    :param area: (2,) X^max and Y^max
    :return: the polar actions (..., M, 2) (heading in radians, distance in metres) and, per UAV, whether its move
        was shortened at the edge (..., M)
    """
    unit = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    norm = np.hypot(unit[..., 0], unit[..., 1])
    delta = d_max * unit / np.maximum(norm, 1.0)[..., None]
    # The largest s <= 1 with 0 <= x + s delta <= X^max per axis: (room ahead) / |delta| where the UAV moves.
    room = np.where(delta > 0.0, area - uav_xy, uav_xy)
    with np.errstate(divide="ignore", invalid="ignore"):
        limit = np.where(delta != 0.0, room / np.abs(delta), np.inf)
    scale = np.clip(limit.min(axis=-1), 0.0, 1.0)
    polar = np.stack([np.arctan2(delta[..., 1], delta[..., 0]), scale * np.hypot(delta[..., 0], delta[..., 1])], -1)
    return polar, scale < 1.0


class DisplacementActions(gym.ActionWrapper):
    """``UavMecEnv`` with displacement actions ``Box([-1, 1], shape=(M, 2))``: zero hovers, the area is geofenced.

    A non-finite action raises ``ValueError``; one outside the box is clipped to it. Every ``info`` gains
    ``boundary_stops`` (moves shortened at the edge this slot) and the final one ``episode_boundary_stops``.

    :param env: a ``UavMecEnv`` (or a wrapper of one)
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.action_space = spaces.Box(-1.0, 1.0, shape=env.action_space.shape, dtype=np.float32)
        self._stops = 0
        self._episode_stops = 0

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._episode_stops = 0
        return self.env.reset(**kwargs)

    def action(self, action: Any) -> np.ndarray:
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite, got {action.tolist()}")
        base = self.env.unwrapped
        polar, stopped = displacement_moves(action, base.uav_xy, base.d_max, base.area)
        self._stops = int(stopped.sum())
        return polar

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(self.action(action))
        self._episode_stops += self._stops
        info = {**info, "boundary_stops": self._stops}
        if terminated or truncated:
            info["episode_boundary_stops"] = self._episode_stops
        return obs, reward, terminated, truncated, info


def displacement_toward(uav_xy: np.ndarray, targets: np.ndarray, d_max: float) -> np.ndarray:
    """The displacement action flying each UAV straight toward its target, at most ``d_max`` (float32): the
    target's offset in units of d^max, scaled into the unit disc when it lies farther."""
    delta = np.asarray(targets, dtype=np.float64) - uav_xy
    reach = np.maximum(np.hypot(delta[..., 0], delta[..., 1]), d_max)[..., None]
    return (delta / reach).astype(np.float32)
