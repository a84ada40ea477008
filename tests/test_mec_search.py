"""The priced search of Case 1 and its grid-priced baseline (envs/mec_search.py), and ``armait solve --scenario mec
--planners grid-priced``."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from armait.cli import main
from armait_envs.mec import UavMecEnv
from armait_envs.mec_actions import DisplacementActions
from armait_envs.mec_baselines import Hover
from armait_envs.mec_search import (
    GridPriced,
    UniformPriced,
    grid_moves,
    grid_proposals,
    in_area_proposals,
    priced_search,
)

SMALL = {"n_ues": 15, "n_uavs": 3, "n_slots": 6}


def test_the_grid_is_hover_and_16_headings_at_half_and_full_d_max() -> None:
    moves = grid_moves()
    assert moves.shape == (33, 2)
    np.testing.assert_array_equal(moves[0], [0.0, 0.0])
    half, full = np.hypot(*moves[1:17].T), np.hypot(*moves[17:].T)
    np.testing.assert_allclose(half, 0.5)
    np.testing.assert_allclose(full, 1.0)
    # Headings from -pi in steps of pi / 8, the same 16 at both radii.
    headings = np.arctan2(moves[17:, 1], moves[17:, 0])
    np.testing.assert_allclose(np.mod(headings + np.pi + 1e-9, 2 * np.pi) - 1e-9, np.arange(16) * np.pi / 8, atol=1e-12)
    np.testing.assert_allclose(moves[1:17], 0.5 * moves[17:])
    root = math.sqrt(0.5)
    for row, expected in {
        1: (-0.5, 0.0),  # west, -pi
        3: (-0.5 * root, -0.5 * root),  # south-west, -3 pi / 4
        5: (0.0, -0.5),  # south
        9: (0.5, 0.0),  # east
        13: (0.0, 0.5),  # north
        17: (-1.0, 0.0),
        25: (1.0, 0.0),
        27: (root, root),  # north-east, pi / 4
    }.items():
        np.testing.assert_allclose(moves[row], expected, atol=1e-12)


def test_grid_proposals_keep_every_end_point_in_the_area() -> None:
    moves, d_max, area = grid_moves(), 30.0, np.array([400.0, 400.0])
    uav_xy = np.array([[10.0, 200.0], [200.0, 200.0]])
    proposals = grid_proposals(moves, uav_xy, d_max, area)
    assert proposals.shape == (33, 2, 2)
    # 10 m from the west edge: 10 + 15 cos(h) < 0 for cos(h) < -2/3 (h = -pi, +-7 pi / 8, +-3 pi / 4) and
    # 10 + 30 cos(h) < 0 for cos(h) < -1/3 (those and +-5 pi / 8): those 12 become hovering.
    dropped = [1, 2, 3, 15, 16, 17, 18, 19, 20, 30, 31, 32]
    np.testing.assert_array_equal(proposals[dropped, 0], 0.0)
    kept = [k for k in range(33) if k not in dropped]
    np.testing.assert_array_equal(proposals[kept, 0], moves[kept])
    np.testing.assert_array_equal(proposals[:, 1], moves)  # in the middle, all 33
    ends = uav_xy[None] + d_max * proposals
    assert ((ends >= 0.0) & (ends <= area)).all()


def test_grid_priced_is_deterministic_and_never_worse_than_hovering() -> None:
    env = UavMecEnv(**SMALL)
    planner = GridPriced()

    def propose(obs: dict[str, np.ndarray], uav_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros_like(uav_xy), grid_proposals(grid_moves(), uav_xy, env.d_max, env.area)

    for seed in (0, 1, 2):
        instance = env.sample_instance(seed=seed)
        info = planner.evaluate(env, instance, seed=seed)
        assert info["episode_boundary_violations"] == 0 and info["episode_boundary_stops"] == 0
        assert planner.evaluate(env, instance, seed=seed + 7)["episode_energy_j"] == info["episode_energy_j"]
        hover = Hover().evaluate(env, instance, seed=seed)["episode_energy_j"]
        assert info["episode_energy_j"] <= hover
        # Slot by slot: the joint move each slot keeps costs no more than hovering from the same state, which the
        # first UAV's row 0 prices.
        env.reset(options={"instance": instance})
        moves = priced_search(env, 33, propose)
        flight = DisplacementActions(UavMecEnv(**SMALL))
        flight.reset(options={"instance": instance})
        for action in moves:
            hover_cost = flight.unwrapped.price_positions(flight.unwrapped.uav_xy)
            assert flight.step(action)[4]["energy_step_j"] <= hover_cost + 1e-9


def test_the_priced_search_refuses_other_matchings() -> None:
    env = UavMecEnv(**SMALL, matching="min_cost")
    with pytest.raises(ValueError, match="greedy matching"):
        GridPriced().evaluate(env, env.sample_instance(seed=0))


def test_solve_mec_flies_grid_priced_and_one_step_pricing(tmp_path) -> None:
    out = tmp_path / "mec.json"
    argv = ["solve", "--scenario", "mec", "--seeds", "3,4", "--n-ues", "15", "--n-uavs", "3", "--n-slots", "6"]
    planners = "grid-priced,one_step_pricing,uniform-priced,hover"
    assert main([*argv, "--planners", planners, "--json", str(out)]) == 0
    payload = json.loads(out.read_text())
    assert payload["planners"] == planners.split(",")
    rows = payload["results"]
    assert [(row["seed"], row["planner"]) for row in rows] == [(s, p) for s in (3, 4) for p in planners.split(",")]
    env = UavMecEnv(**SMALL)
    for row in rows:
        assert row["boundary_violations"] == 0 and "solve_time_s" in row  # reported, never asserted on
        if row["planner"] == "grid-priced":
            expected = GridPriced().evaluate(env, env.sample_instance(seed=row["seed"]), seed=row["seed"])
            assert row["energy_j"] == expected["episode_energy_j"]
        if row["planner"] == "uniform-priced":  # its draws seeded by the instance's seed
            expected = UniformPriced().evaluate(env, env.sample_instance(seed=row["seed"]), seed=row["seed"])
            assert row["energy_j"] == expected["episode_energy_j"]
    energy = {(row["seed"], row["planner"]): row["energy_j"] for row in rows}
    assert all(energy[(s, "grid-priced")] <= energy[(s, "hover")] for s in (3, 4))


def test_uniform_priced_draws_in_area_moves_from_the_disc_reproducibly() -> None:
    """The ablation row's proposals: hovering, then moves whose lengths are uniform over the unit disc's area (their
    squared lengths uniform on [0, 1]: mean 1/2), each ending in the area; the same seed flies the same plan."""
    env = UavMecEnv(**SMALL)
    planner = UniformPriced()
    env.reset(options={"instance": env.sample_instance(seed=4)})
    draw = planner.proposals(env, seed=3)
    moves = np.concatenate([draw() for _ in range(200)])
    assert moves.shape == (200 * 32, SMALL["n_uavs"], 2)
    squared = (moves**2).sum(axis=-1)
    assert squared.max() <= 1.0 and abs(squared[squared > 0].mean() - 0.5) < 0.02
    assert np.all(moves[::32] == 0.0)  # row 0 hovers
    inside = in_area_proposals(draw(), env.uav_xy, env.d_max, env.area)
    ends = env.uav_xy[None] + env.d_max * inside
    assert np.all((ends >= 0.0) & (ends <= env.area))
    instance = env.sample_instance(seed=5)
    first = planner.evaluate(env, instance, seed=1)
    assert first["episode_boundary_violations"] == 0
    assert planner.evaluate(env, instance, seed=1)["episode_energy_j"] == first["episode_energy_j"]
    assert first["episode_energy_j"] <= Hover().evaluate(env, instance, seed=1)["episode_energy_j"]
    with pytest.raises(ValueError, match="n_rows must be an integer >= 2, got 1"):
        UniformPriced(1)
