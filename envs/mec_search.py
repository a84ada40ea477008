"""The priced search of Case 1 and the non-learned planners built on it.

:func:`priced_search` is the search behind the continuous planner's ``search="priced"``
(:mod:`armait.mec_continuous`) and behind :class:`GridPriced`: at every slot, one UAV after the other, it prices
that UAV's proposed moves on the coming slot with the env's own costs and greedy matching (eqs. (10)-(19),
Algorithm 3; :meth:`armait_envs.mec_batched.MecVecEnv.price`, no state changed), the other UAVs at their choice so far,
and keeps the cheapest. Only where the proposals come from differs: the continuous planner draws them from its
policy, :class:`GridPriced` takes a fixed grid (:func:`grid_moves`) and :class:`UniformPriced` uniform random moves.

Moves are displacement actions (:mod:`armait_envs.mec_actions`): a vector in the unit disc, times d^max, whose zero
hovers.
"""

from __future__ import annotations

import abc
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from armait_envs.baselines import Baseline
from armait_envs.mec import UavMecEnv
from armait_envs.mec_actions import DisplacementActions
from armait_envs.mec_baselines import heading_offsets
from armait_envs.mec_moves import OneStepPricing

#: ``propose(obs, uav_xy)`` -> (the starting moves (M, 2), the proposals (K, M, 2)): called once per slot with the
#: observation of the search's K rows (all at one state) and the UAV positions (M, 2) in metres.
Proposer = Callable[[dict[str, np.ndarray], np.ndarray], tuple[np.ndarray, np.ndarray]]


def priced_search(base: UavMecEnv, n_rows: int, propose: Proposer) -> np.ndarray:
    """The displacement actions (T, M, 2) of the priced search on the episode ``base`` was just reset to.

    At every slot, UAV ``j`` in index order compares K joint moves: row 0 holds the choice so far (at first the
    starting moves of ``propose``), row ``k >= 1`` the same with UAV ``j``'s move replaced by proposal ``k``. It keeps
    the cheapest row on the coming slot (the first of equals, so ties keep the choice so far), and the next UAV
    starts from it. The chosen joint move is then flown and the next slot is searched from there.

    :param base: the MEC env, reset to the episode to plan (its instance and configuration are read, never stepped)
    :param n_rows: K, the joint moves priced per UAV and slot
    :param propose: the proposals of each slot (:data:`Proposer`); row 0 of the proposals is not read
    :raises ValueError: when ``base`` does not use the greedy matching, the one :class:`MecVecEnv` batches
    """
    from armait_envs.mec_batched import MecVecEnv

    if base.config.get("matching", "greedy") != "greedy":
        raise ValueError(f"the priced search prices with the greedy matching, got matching={base.config['matching']!r}")
    instance = base.instance
    config = {**base.config, "n_ues": len(instance["ue_xy"]), "max_ues": base.max_ues}
    venv = MecVecEnv(n_rows, **config)  # every row flies the chosen moves: one state, K rows to price
    venv.set_options({"instance": instance})
    obs = venv.reset()
    shape = venv.action_space.shape
    moves = np.zeros((base.n_slots, *shape))
    for slot in range(base.n_slots):
        chosen, proposals = propose(obs, venv.uav_xy[0].copy())
        for uav in range(shape[0]):
            candidates = np.repeat(chosen[None], n_rows, axis=0)
            candidates[1:, uav] = proposals[1:, uav]
            chosen = candidates[int(np.argmin(venv.price(candidates)))]
        moves[slot] = chosen
        obs = venv.step(np.repeat(chosen[None], n_rows, axis=0))[0]
    return moves


def grid_moves(n_headings: int = 16, distance_fractions: tuple[float, ...] = (0.5, 1.0)) -> np.ndarray:
    """The fixed grid of displacement actions: hovering, then ``n_headings`` headings from -pi at each distance
    (33 moves at the defaults: 16 headings x {d^max / 2, d^max}), the candidates of ``greedy_move`` and of the
    move-choice planner (:class:`armait_envs.mec_moves.MecMoveChoice`).

    :param n_headings: headings per distance
    :param distance_fractions: move lengths as fractions of d^max, each in (0, 1]
    """
    if isinstance(n_headings, bool) or not isinstance(n_headings, int) or n_headings < 1:
        raise ValueError(f"n_headings must be an int >= 1, got {n_headings!r}")
    if not distance_fractions or any(not 0.0 < f <= 1.0 for f in distance_fractions):
        raise ValueError(f"distance_fractions must be non-empty, each in (0, 1], got {distance_fractions!r}")
    return heading_offsets(n_headings, tuple(distance_fractions), 1.0)


def grid_proposals(moves: np.ndarray, uav_xy: np.ndarray, d_max: float, area: np.ndarray) -> np.ndarray:
    """Every UAV's grid moves (K, M, 2), a move whose end point would leave the area replaced by hovering.

    Only in-area end points are proposed, as ``greedy_move`` and the move-choice planner keep them: a move the
    geofence would shorten (:mod:`armait_envs.mec_actions`) lands where another, shorter grid move may not, so it is
    left out rather than priced as a point off the grid. A hover in its place changes no choice (ties keep the first
    row).

    :param moves: the grid (K, 2), :func:`grid_moves`
    :param uav_xy: (M, 2) UAV positions in metres
    :param d_max: d^max, metres per slot
    :param area: (2,) X^max and Y^max
    """
    return in_area_proposals(np.broadcast_to(moves[:, None, :], (len(moves), *uav_xy.shape)), uav_xy, d_max, area)


def in_area_proposals(moves: np.ndarray, uav_xy: np.ndarray, d_max: float, area: np.ndarray) -> np.ndarray:
    """Per-UAV moves (K, M, 2), each whose end point would leave the area replaced by hovering (as in
    :func:`grid_proposals`).

    :param moves: (K, M, 2) displacement actions
    :param uav_xy: (M, 2) UAV positions in metres
    :param d_max: d^max, metres per slot
    :param area: (2,) X^max and Y^max
    """
    ends = uav_xy[None, :, :] + d_max * moves
    inside = np.all((ends >= 0.0) & (ends <= area), axis=2)
    return np.where(inside[..., None], moves, 0.0)


class PricedProposals(Baseline):
    """A priced search (:func:`priced_search`) whose proposals need no policy: each UAV, one after the other, takes
    the proposal that costs the least on the coming slot under the env's own model, the UAVs after it hovering.
    Subclasses say where the proposals come from (:meth:`proposals`)."""

    def evaluate(self, env: gym.Env, instance: dict[str, np.ndarray], seed: int | None = None) -> dict[str, Any]:
        base = env.unwrapped
        if not isinstance(base, UavMecEnv):
            raise ValueError(f"{type(self).__name__} plans for UavMecEnv, got {type(base).__name__}")
        # Through ``env`` itself, not its base: a wrapper that records the flight sees every step.
        flight = DisplacementActions(env)
        flight.reset(seed=seed, options={"instance": instance})
        start = time.perf_counter()
        info: dict[str, Any] = {}
        for action in self.plan(base, seed):
            info = flight.step(action)[4]
        return {**info, "solve_time_s": time.perf_counter() - start}

    def plan(self, base: UavMecEnv, seed: int | None = None) -> np.ndarray:
        """The displacement actions (T, M, 2) of the search on the episode ``base`` was just reset to (read, never
        stepped): the plan :meth:`evaluate` flies, and the expert a continuous policy may clone.

        :param seed: the seed of the proposals' draws, where they are drawn
        """
        hover = np.zeros((base.n_uavs, 2))
        proposals = self.proposals(base, seed)

        def propose(obs: dict[str, np.ndarray], uav_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return hover, in_area_proposals(proposals(), uav_xy, base.d_max, base.area)

        return priced_search(base, self.n_rows, propose)

    #: K, the joint moves priced per UAV and slot.
    n_rows: int

    @abc.abstractmethod
    def proposals(self, base: UavMecEnv, seed: int | None) -> Callable[[], np.ndarray]:
        """A function giving each slot's proposals (K, M, 2), row 0 unread, for one episode of ``base``."""


class GridPriced(PricedProposals):
    """The priced search over a fixed grid of moves (:func:`grid_moves`, in-area end points only). No learning and no
    randomness: the plan depends on the instance alone.

    It is the continuous planner's search with proposals that need no policy, so it is the bar a learned proposal
    distribution must clear (issue 36).

    :param n_headings: headings per distance (:func:`grid_moves`)
    :param distance_fractions: move lengths as fractions of d^max (:func:`grid_moves`)
    """

    name = "grid-priced"
    description = "the priced search over a fixed grid of moves (hover and 16 headings x {d_max / 2, d_max})"

    def __init__(self, n_headings: int = 16, distance_fractions: tuple[float, ...] = (0.5, 1.0)) -> None:
        self.moves = grid_moves(n_headings, distance_fractions)
        self.n_rows = len(self.moves)

    def proposals(self, base: UavMecEnv, seed: int | None) -> Callable[[], np.ndarray]:
        grid = np.broadcast_to(self.moves[:, None, :], (self.n_rows, base.n_uavs, 2))
        return lambda: grid


class UniformPriced(PricedProposals):
    """The priced search over hovering and ``n_rows - 1`` moves per UAV drawn uniformly from the unit disc at every
    slot (seeded): what the search finds with proposals that know nothing, the ablation row a learned proposal
    distribution is measured against (issue 36).

    :param n_rows: K, hovering and the draws, as the continuous planner's 32 priced moves
    """

    name = "uniform-priced"
    description = "the priced search over hovering and 31 uniform random moves per UAV and slot"

    def __init__(self, n_rows: int = 32) -> None:
        if isinstance(n_rows, bool) or not isinstance(n_rows, int) or n_rows < 2:
            raise ValueError(f"n_rows must be an integer >= 2, got {n_rows!r}")
        self.n_rows = n_rows

    def proposals(self, base: UavMecEnv, seed: int | None) -> Callable[[], np.ndarray]:
        rng = np.random.default_rng(seed)

        def draw() -> np.ndarray:
            # uniform over the disc's area: heading uniform, radius the square root of a uniform
            heading = rng.uniform(-np.pi, np.pi, (self.n_rows, base.n_uavs))
            radius = np.sqrt(rng.uniform(0.0, 1.0, (self.n_rows, base.n_uavs)))
            moves = np.stack([radius * np.cos(heading), radius * np.sin(heading)], axis=-1)
            moves[0] = 0.0
            return moves

        return draw


#: The non-learned Case 1 planners that price their moves on the coming slot with the env's own model, by table
#: name: with :data:`armait_envs.mec_baselines.MEC_BASELINES`, the rows every Case 1 table holds (issue 36).
PRICED_BASELINES: dict[str, Callable[[], Baseline]] = {
    OneStepPricing.name: OneStepPricing,
    GridPriced.name: GridPriced,
}
#: Ablation rows beside :data:`PRICED_BASELINES`, weaker than both and so not in every table: ``armait solve
#: --planners`` and ``benchmarks/mec_planner.py`` offer them.
ABLATION_BASELINES: dict[str, Callable[[], Baseline]] = {UniformPriced.name: UniformPriced}
