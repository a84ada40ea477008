"""Classical solvers: replayed routes are feasible and the env's energy equals an independent float64 pricing."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from armait_envs.data_collection import UavDataCollectionEnv
from armait_envs.solvers import (
    SOLVERS,
    GreedySolver,
    NearestSolver,
    PyVrpSolver,
    SavingsSolver,
    SweepSolver,
    sweep_sectors,
    tours_needed,
)


def naive_route_energy(instance: dict[str, np.ndarray], routes: list[list[int]]) -> float:
    """Paper-default constants, written out: 7.5 J/m flight, 150 J per climb or descent, WPT hover per device."""
    total = 0.0
    for route in routes:
        if not route:
            continue
        stops = [instance["depot_xy"], *[instance["devices_xy"][i] for i in route], instance["depot_xy"]]
        length = sum(math.dist(a, b) for a, b in zip(stops[:-1], stops[1:], strict=True))
        total += 7.5 * length + 2 * 150.0
        for i in route:
            t_col = float(instance["data_mb"][i])  # 1024 KB per MB at 1024 KB/s
            t_ch = 0.5 * t_col / 50.0
            total += 50.0 * (t_col + t_ch) + 50.0 * t_ch + 0.5 * t_col
    return total


@pytest.fixture(scope="module")
def env_and_instance():
    env = UavDataCollectionEnv(n_devices=40, n_uavs=3, storage_mb=20.0)
    return env, env.sample_instance(11)


@pytest.mark.parametrize("name", sorted(SOLVERS))
def test_routes_are_feasible_and_priced_like_the_model(name, env_and_instance):
    env, instance = env_and_instance
    solver = SOLVERS[name]() if name != "pyvrp" else PyVrpSolver(time_limit_s=0.5)
    routes = solver.solve(instance, env, seed=0)
    info = env.replay_routes(routes, instance=instance)
    assert info["invalid_actions"] == 0 and info["conflicts"] == 0
    assert info["routes"] == [list(r) for r in routes] + [[]] * (env.n_uavs - len(routes))
    assert info["uncollected"] == 0  # 40 devices of <= 1.5 MB fit 3 x 20 MB with ample battery
    assert info["energy_j"] == pytest.approx(naive_route_energy(instance, routes), rel=1e-12)


def test_pyvrp_energy_matches_its_own_objective(env_and_instance):
    env, instance = env_and_instance
    solver = PyVrpSolver(time_limit_s=0.5)
    info = solver.evaluate(env, instance, seed=1)
    # PyVRP rounds every duration up to a millijoule: at most one unit per edge and per service.
    slack = (2 * 40 + env.n_uavs) * 1e-3
    assert solver.last_energy_j == pytest.approx(info["energy_j"], abs=slack)
    assert solver.last_energy_j >= info["energy_j"]


def test_pyvrp_beats_greedy_and_sweep(env_and_instance):
    env, instance = env_and_instance
    pyvrp_energy = PyVrpSolver(time_limit_s=1.0).evaluate(env, instance, seed=0)["energy_j"]
    for solver in (GreedySolver(), SweepSolver()):
        assert pyvrp_energy <= solver.evaluate(env, instance)["energy_j"]


def test_tight_battery_leaves_devices_uncollected_but_feasible():
    env = UavDataCollectionEnv(n_devices=30, n_uavs=2, battery_mah=40.0)
    instance = env.sample_instance(5)
    for solver in (PyVrpSolver(time_limit_s=0.3), GreedySolver(), SweepSolver(), NearestSolver(), SavingsSolver()):
        info = solver.evaluate(env, instance, seed=0)
        assert info["invalid_actions"] == 0
        assert 0 < info["uncollected"] < 30
        assert (np.array(info["battery_left_j"]) >= 0).all()


def test_sweep_sectors_hold_equal_data():
    env = UavDataCollectionEnv(n_devices=400, n_uavs=4)
    instance = env.sample_instance(2)
    sector = sweep_sectors(instance, 4)
    np.testing.assert_array_equal(SweepSolver().sectors(instance, env), sector)
    shares = np.array([instance["data_mb"][sector == k].sum() for k in range(4)]) / instance["data_mb"].sum()
    np.testing.assert_allclose(shares, 0.25, atol=0.01)


def test_solver_rejects_bad_instance_and_time_limit():
    env = UavDataCollectionEnv(n_devices=3, n_uavs=1)
    with pytest.raises(ValueError, match="time_limit_s must be > 0, got 0"):
        PyVrpSolver(time_limit_s=0)
    with pytest.raises(ValueError, match="instance is missing key"):
        GreedySolver().solve({"depot_xy": [0, 0]}, env)
    with pytest.raises(ValueError, match="route entry must be a device index"):
        env.replay_routes([[7]], instance=env.sample_instance(0))


def test_sweep_tours_cuts_one_sector_per_tour_the_data_needs():
    env = UavDataCollectionEnv(n_devices=1000, n_uavs=10)
    instance = env.sample_instance(3)
    # Hand count: the data over 97 % of a 150 MB store, rounded up.
    expected = int(np.ceil(instance["data_mb"].sum() / (0.97 * 150.0)))
    assert tours_needed(instance, env) == expected == 6
    solver = SOLVERS["sweep-tours"]()
    assert solver.name == "sweep-tours"
    assert len(np.unique(solver.sectors(instance, env))) == expected
    info = solver.evaluate(env, instance)
    assert sum(1 for route in info["routes"] if route) == expected
    assert info["invalid_actions"] == 0
    # a fleet smaller than the tours: one sector per UAV
    small = UavDataCollectionEnv(n_devices=1000, n_uavs=3)
    assert len(np.unique(solver.sectors(instance, small))) == 3


def line_instance(xs: list[float], data_mb: float = 1.0) -> dict[str, np.ndarray]:
    """Devices on the horizontal line through the depot (500 m, 500 m), at offsets ``xs`` (m) from it."""
    xy = np.array([[500.0 + x, 500.0] for x in xs])
    return {"depot_xy": np.array([500.0, 500.0]), "devices_xy": xy, "data_mb": np.full(len(xs), data_mb)}


def test_nearest_flies_one_tour_in_nearest_neighbour_order():
    env = UavDataCollectionEnv(n_devices=3, n_uavs=2)
    # Hand-worked: from the depot 10 m (device 0); from there 15 m to device 2 beats 22 m to device 1; then device 1.
    routes = NearestSolver().solve(line_instance([10.0, -12.0, 25.0]), env)
    assert routes == [[0, 2, 1], []]


def test_nearest_starts_the_next_uav_when_storage_sends_the_first_home():
    env = UavDataCollectionEnv(n_devices=4, n_uavs=3, storage_mb=2.5)
    routes = NearestSolver().solve(line_instance([10.0, 20.0, 30.0, 40.0]), env)
    assert routes == [[0, 1], [2, 3], []]  # two 1 MB devices fill 2.5 MB; the second UAV flies the rest


def test_savings_matches_the_brute_force_optimum_on_a_line_and_is_deterministic():
    env = UavDataCollectionEnv(n_devices=6, n_uavs=2)
    instance = line_instance([30.0, -40.0, 80.0, -90.0, 150.0, 10.0])
    routes = SavingsSolver().solve(instance, env)
    assert routes == SavingsSolver().solve(instance, env)
    optimum = min(
        naive_route_energy(instance, [list(order[:cut]), list(order[cut:])])
        for order in itertools.permutations(range(6))
        for cut in range(7)
    )
    # On a line the savings of joining the two sides beat flying two climbs and descents: one out-and-back tour.
    assert naive_route_energy(instance, routes) == pytest.approx(optimum, rel=1e-9)


def test_savings_splits_the_tours_the_storage_needs():
    env = UavDataCollectionEnv(n_devices=30, n_uavs=4, storage_mb=12.0)
    instance = env.sample_instance(7)
    info = SavingsSolver().evaluate(env, instance, seed=0)
    served = [route for route in info["routes"] if route]
    assert info["uncollected"] == 0 and info["invalid_actions"] == 0
    assert len(served) >= tours_needed(instance, env) >= 2
    assert all(instance["data_mb"][route].sum() <= 12.0 for route in served)


def test_warm_start_keeps_its_budget_and_never_worsens_its_start():
    import time

    from armait_envs.solvers import SavingsSolver, WarmStartPyVrp, plan_cost_j, warm_pyvrp

    env = UavDataCollectionEnv(n_devices=60, n_uavs=4)
    instance = env.sample_instance(seed=5)
    start = time.perf_counter()
    solver = warm_pyvrp(0.5)
    routes = solver.solve(instance, env, seed=0)
    assert time.perf_counter() - start < 30  # a bound on a hang, not a timing check: the budget is 0.5 s
    assert set(solver.last_split_s) == {"construction_s", "pyvrp_s"}
    starts = [plan_cost_j(env, instance, s.solve(instance, env, seed=0)) for s in solver.starters]
    assert plan_cost_j(env, instance, routes) <= min(starts)
    with pytest.raises(ValueError, match="time_limit_s"):
        WarmStartPyVrp([SavingsSolver()], float("inf"))
    with pytest.raises(ValueError, match="starters"):
        WarmStartPyVrp([], 1.0)


def test_a_warm_start_left_too_little_of_its_budget_returns_its_start_without_searching(monkeypatch):
    """A starter that spends 95 % of the budget leaves PyVRP no time for its set-up: the search is skipped (it could
    only run past the budget) and the starter's plan comes back."""
    import time

    from armait_envs.solvers import PyVrpSolver, SavingsSolver, WarmStartPyVrp

    class SlowSavings(SavingsSolver):
        def solve(self, instance, env, seed=None):
            time.sleep(0.95)
            return super().solve(instance, env, seed=seed)

    def no_search(*args, **kwargs):
        raise AssertionError("PyVRP's search started with 5 % of the budget left")

    monkeypatch.setattr(PyVrpSolver, "search", no_search)
    env = UavDataCollectionEnv(n_devices=30, n_uavs=4)
    instance = env.sample_instance(seed=2)
    solver = WarmStartPyVrp([SlowSavings()], 1.0)
    assert solver.solve(instance, env, seed=0) == SavingsSolver().solve(instance, env, seed=0)


def test_a_warm_search_starts_from_the_given_plan():
    """PyVRP stopped before its first iteration returns its initial solution: the given plan, not a random one."""
    from armait_envs.solvers import PyVrpSolver, SavingsSolver

    env = UavDataCollectionEnv(n_devices=30, n_uavs=4)
    instance = env.sample_instance(seed=2)
    start = SavingsSolver().solve(instance, env, seed=0)
    searched = PyVrpSolver().search(instance, env, lambda cost: True, seed=0, initial_routes=start)
    assert sorted(map(sorted, searched)) == sorted(map(sorted, (route for route in start if route)))


def test_integer_model_in_row_blocks_equals_the_whole_matrix(monkeypatch):
    import armait_envs.solvers

    env = UavDataCollectionEnv(n_devices=30, n_uavs=4)
    instance = env.sample_instance(seed=3)
    model, xy = env.model, np.vstack([instance["depot_xy"], instance["devices_xy"]])
    expected = np.zeros((31, 31), dtype=np.int64)
    for i, j in itertools.product(range(31), repeat=2):  # edge by edge: flight, plus the climb at the depot's edges
        if i != j:
            energy = float(model.flight_j(math.dist(xy[i], xy[j]))) + model.climb_j * ((i == 0) + (j == 0))
            expected[i, j] = math.ceil(energy / armait_envs.solvers.ENERGY_UNIT_J)
    monkeypatch.setattr(armait_envs.solvers, "MODEL_ROW_BLOCK", 7)  # blocks that do not divide N + 1
    assert np.array_equal(armait_envs.solvers.integer_model(instance, env).flight, expected)
