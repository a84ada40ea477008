"""The move-choice wrapper of the MEC env (envs/mec_moves.py) and the env's what-if pricing."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from armait_envs.mec import UavMecEnv
from armait_envs.mec_baselines import move_toward
from armait_envs.mec_moves import N_CANDIDATE_FEATURES, MecMoveChoice, best_saving_choice

SMALL = {"n_ues": 12, "n_uavs": 2, "n_slots": 3}


def test_price_positions_is_what_step_charges() -> None:
    env = UavMecEnv(**SMALL)
    env.reset(seed=3)
    targets = np.clip(env.uav_xy + np.array([[20.0, -10.0], [-25.0, 5.0]]), 0.0, env.area)
    priced = env.price_positions(targets)
    _, _, _, _, info = env.step(move_toward(env.uav_xy, targets, env.d_max))
    assert priced == pytest.approx(info["energy_step_j"], rel=1e-6)


def test_price_positions_after_the_episode_is_refused() -> None:
    env = UavMecEnv(**SMALL)
    env.reset(seed=0)
    for _ in range(SMALL["n_slots"]):
        env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    with pytest.raises(RuntimeError, match="no coming slot"):
        env.price_positions(env.uav_xy)


def test_every_hover_choice_replays_the_hovering_episode() -> None:
    moves = MecMoveChoice(UavMecEnv(**SMALL))
    obs, _ = moves.reset(seed=5)
    assert obs["nodes"].shape == (moves.n_candidates, N_CANDIDATE_FEATURES)
    assert moves.observation_space.contains(obs)
    rewards, done, decisions = [], False, 0
    while not done:
        obs, reward, done, _, info = moves.step(0)  # candidate 0 is hovering
        rewards.append(reward)
        decisions += 1
    assert decisions == moves.max_episode_length == SMALL["n_slots"] * SMALL["n_uavs"]
    # Only the last UAV of a slot ends the slot: the other decisions earn nothing.
    assert all(r == 0.0 for i, r in enumerate(rewards) if (i + 1) % SMALL["n_uavs"])

    hover = UavMecEnv(**SMALL)
    hover.reset(seed=5)
    for _ in range(SMALL["n_slots"]):
        *_, reference = hover.step(np.zeros(hover.action_space.shape, dtype=np.float32))
    assert info["episode_energy_j"] == pytest.approx(reference["episode_energy_j"])
    assert sum(rewards) == pytest.approx(-reference["episode_energy_j"] / hover.reward_scale)


def test_saving_feature_matches_a_stepped_copy() -> None:
    moves = MecMoveChoice(UavMecEnv(**SMALL))
    obs, _ = moves.reset(seed=7)
    base = moves.base
    ends, inside = moves.candidate_ends()
    hover_copy = copy.deepcopy(base)
    *_, hover_info = hover_copy.step(np.zeros(base.action_space.shape, dtype=np.float32))
    for k in np.flatnonzero(inside)[:6]:
        stepped = copy.deepcopy(base)
        targets = base.uav_xy
        targets[0] = ends[k]
        *_, info = stepped.step(move_toward(base.uav_xy, targets, base.d_max))
        saving = hover_info["energy_step_j"] - info["energy_step_j"]
        assert obs["nodes"][k, 4] * moves.energy_unit == pytest.approx(saving, rel=1e-5, abs=1e-6)
    best = best_saving_choice(obs)
    assert obs["nodes"][best, 5] == 0.0
    assert obs["nodes"][best, 4] == obs["nodes"][inside, 4].max()


def test_moves_leaving_the_area_are_masked_and_refused() -> None:
    moves = MecMoveChoice(UavMecEnv(**SMALL))
    instance = moves.base.sample_instance(seed=1)
    instance["uav_xy"] = np.array([[0.0, 0.0], [200.0, 200.0]])
    obs, _ = moves.reset(options={"instance": instance})
    ends, inside = moves.candidate_ends()
    assert np.array_equal(obs["action_mask"][0] > 0, inside)
    assert not inside.all() and inside[0]
    outside = int(np.flatnonzero(~inside)[0])
    with pytest.raises(ValueError, match=f"action {outside} is not a valid candidate of UAV 0"):
        moves.step(outside)
    with pytest.raises(ValueError, match="is not a valid candidate"):
        moves.step(moves.n_candidates)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_headings": 0}, "n_headings must be an int >= 1"),
        ({"distance_fractions": ()}, "distance_fractions must be non-empty"),
        ({"distance_fractions": (0.5, 1.5)}, "each in \\(0, 1\\]"),
        ({"passes": 0}, "passes must be an int >= 1"),
        ({"start": "random"}, "start must be one of"),
    ],
)
def test_bad_candidate_sets_are_refused(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        MecMoveChoice(UavMecEnv(**SMALL), **kwargs)


def test_only_the_mec_env_is_wrapped() -> None:
    from armait_envs.data_collection import UavDataCollectionEnv

    with pytest.raises(ValueError, match="wraps a UavMecEnv, got UavDataCollectionEnv"):
        MecMoveChoice(UavDataCollectionEnv(n_devices=5))


def test_a_second_pass_revises_each_uav_against_all_the_others() -> None:
    moves = MecMoveChoice(UavMecEnv(**SMALL), passes=2)
    obs, _ = moves.reset(seed=11)
    base = moves.base
    start = base.uav_xy
    first = best_saving_choice(obs)
    obs, reward, *_ = moves.step(first)  # UAV 0, pass 1
    assert reward == 0.0 and moves.deciding_uav == 1
    second = best_saving_choice(obs)
    obs, reward, *_ = moves.step(second)  # UAV 1, pass 1: the slot is not flown yet
    assert reward == 0.0 and moves.deciding_uav == 0 and base.slot == 0
    # Pass 2, UAV 0: its savings are priced with UAV 1 at its chosen end point and UAV 0 back at its start.
    ends, inside = moves.candidate_ends()
    uav1_end = start[1] + moves.offsets[second]
    for k in np.flatnonzero(inside)[:5]:
        hover = base.price_positions(np.stack([start[0], uav1_end]))
        moved = base.price_positions(np.stack([ends[k], uav1_end]))
        expected = hover - moved if abs(hover - moved) > 1e-6 * moves.energy_unit else 0.0
        assert obs["nodes"][k, 4] * moves.energy_unit == pytest.approx(expected, rel=1e-5, abs=1e-6)
    decisions = 2
    done = False
    while not done:
        obs, _, done, _, info = moves.step(best_saving_choice(obs))
        decisions += 1
    assert decisions == moves.max_episode_length == 2 * SMALL["n_uavs"] * SMALL["n_slots"]
    assert info["episode_boundary_violations"] == 0


def test_a_greedy_start_prices_each_choice_against_greedy_moves_plan() -> None:
    from armait_envs.mec_baselines import GreedyMove

    moves = MecMoveChoice(UavMecEnv(**{**SMALL, "n_ues": 30}), start="greedy_move")
    obs, _ = moves.reset(seed=13)
    base = moves.base
    # Where greedy_move would fly the UAVs this slot, read off a stepped copy of the env.
    flown = copy.deepcopy(base)
    greedy = GreedyMove()
    greedy.reset(flown)
    flown.step(greedy.act(None, flown))
    others = flown.uav_xy
    ends, inside = moves.candidate_ends()
    for k in np.flatnonzero(inside)[:6]:
        hover = base.price_positions(np.stack([base.uav_xy[0], others[1]]))
        moved = base.price_positions(np.stack([ends[k], others[1]]))
        expected = hover - moved if abs(hover - moved) > 1e-6 * moves.energy_unit else 0.0
        assert obs["nodes"][k, 4] * moves.energy_unit == pytest.approx(expected, rel=1e-5, abs=1e-6)
