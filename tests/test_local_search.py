"""Local-search polishing (``armait_envs.solvers.LocalSearchPolish``): hand-worked tours, never worse, CLI names."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from armait.cli import main
from armait_envs.baselines import RouteSolver
from armait_envs.data_collection import UavDataCollectionEnv
from armait_envs.solvers import GreedySolver, LocalSearchPolish, SweepSolver, plan_cost_j


class FixedRoutes(RouteSolver):
    """A solver that returns the routes it was given (to polish a chosen plan)."""

    name = "fixed"

    def __init__(self, routes: list[list[int]]) -> None:
        self.routes = routes

    def solve(self, instance, env, seed=None):
        return [list(route) for route in self.routes]


def square_instance() -> dict[str, np.ndarray]:
    corners = np.array([[400.0, 400.0], [600.0, 400.0], [600.0, 600.0], [400.0, 600.0]])
    return {"depot_xy": np.array([500.0, 500.0]), "devices_xy": corners, "data_mb": np.full(4, 5.0)}


def test_a_crossing_tour_is_uncrossed_to_the_hand_worked_length():
    env = UavDataCollectionEnv(n_devices=4, n_uavs=1)
    crossing = FixedRoutes([[0, 2, 1, 3]])
    before = crossing.evaluate(env, square_instance())
    # depot -> corner 0 (100 sqrt 2), two diagonals (200 sqrt 2 each), one side (200), back (100 sqrt 2)
    assert sum(before["route_lengths_m"]) == pytest.approx(600 * math.sqrt(2) + 200)
    after = LocalSearchPolish(crossing).evaluate(env, square_instance())
    # around the square: two half-diagonals and three sides
    assert sum(after["route_lengths_m"]) == pytest.approx(200 * math.sqrt(2) + 600)
    assert sorted(after["routes"][0]) == [0, 1, 2, 3]
    assert after["energy_j"] < before["energy_j"]
    assert after["uncollected"] == 0 and after["invalid_actions"] == 0


@pytest.mark.parametrize("base", [GreedySolver(), SweepSolver()], ids=lambda solver: solver.name)
def test_polishing_never_costs_more_and_keeps_every_device(base):
    env = UavDataCollectionEnv(n_devices=30, n_uavs=3)
    improved = 0
    for seed in range(3):
        instance = env.sample_instance(seed=seed)
        before = plan_cost_j(env, instance, base.solve(instance, env))
        info = LocalSearchPolish(base).evaluate(env, instance, seed=0)
        assert info["energy_j"] + info["penalty_j"] <= before
        assert info["uncollected"] == 0 and info["invalid_actions"] == 0
        improved += info["energy_j"] < before - 1.0
    assert improved >= 2  # nearest-neighbour and sweep tours are rarely 2-opt optimal at N = 30


def test_polishing_is_reproducible_for_a_seed():
    env = UavDataCollectionEnv(n_devices=40, n_uavs=4)
    instance = env.sample_instance(seed=5)
    first = LocalSearchPolish(GreedySolver()).solve(instance, env, seed=3)
    assert LocalSearchPolish(GreedySolver()).solve(instance, env, seed=3) == first


def test_a_tight_plan_that_polishing_cannot_improve_comes_back_unchanged():
    env = UavDataCollectionEnv(n_devices=4, n_uavs=1)
    tour = FixedRoutes([[0, 1, 2, 3]])
    assert LocalSearchPolish(tour).solve(square_instance(), env) == [[0, 1, 2, 3]]


def test_solve_cli_accepts_polished_planner_names(tmp_path, capsys):
    items = []
    for k in range(2):
        inst = UavDataCollectionEnv(n_devices=12, n_uavs=2).sample_instance(seed=k)
        items.append({key: value.tolist() for key, value in inst.items()} | {"n_uavs": 2})
    (tmp_path / "in.json").write_text(json.dumps(items))
    out = tmp_path / "out.json"
    argv = ["solve", "--instances", str(tmp_path / "in.json"), "--planners", "greedy4,greedy4+ls", "--json", str(out)]
    assert main(argv) == 0
    for row in json.loads(out.read_text())["results"]:
        assert row["greedy4+ls"]["energy_wh"] <= row["greedy4"]["energy_wh"] + 1e-12
        assert row["greedy4+ls"]["uncollected"] == 0
    bad = ["solve", "--instances", str(tmp_path / "in.json"), "--planners", "greedy+2opt", "--json", str(out)]
    assert main(bad) == 2
    assert "optionally with the suffix '+ls'" in capsys.readouterr().err


def test_learned_planner_polishes_its_cheapest_candidates():
    from armait.planner import LearnedPlanner, make_policy
    from armait.recipes import CPU_POLICY

    tiny = {**CPU_POLICY, "d_model": 32, "n_heads": 4, "n_layers": 1}
    kwargs = {"n_devices": 20, "n_uavs": 2}
    policy = make_policy(kwargs, tiny)  # untrained: its tours cross, so polishing has work to do
    env = UavDataCollectionEnv(**kwargs)
    instance = env.sample_instance(seed=3)
    plain = LearnedPlanner(policy, kwargs, search="augment").evaluate(env, instance)
    one = LearnedPlanner(policy, kwargs, search="augment", polish=1).evaluate(env, instance)
    three = LearnedPlanner(policy, kwargs, search="augment", polish=3).evaluate(env, instance)
    # polishing the cheapest candidate is at least as good as that candidate; more candidates, at least as good again
    assert three["energy_j"] <= one["energy_j"] < plain["energy_j"]
    assert one["uncollected"] == three["uncollected"] == 0 and three["invalid_actions"] == 0
    with pytest.raises(ValueError, match="polish must be an integer >= 0"):
        LearnedPlanner(policy, kwargs, polish=-1)


def test_polish_count_follows_the_budget():
    from armait.checkpoints import polish_count

    assert [polish_count(n) for n in (20, 100, 150, 500, 5000)] == [4, 4, 2, 1, 1]
