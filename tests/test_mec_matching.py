"""Tests of the MEC association solvers (envs/mec_matching.py): Algorithm 3, the exact MILP and feasibility."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from armait_envs.mec_matching import MATCHINGS, greedy_matching, local_matching, min_cost_matching
from armait_envs.mec_model import SlotCosts, slot_costs

T_MAX, RADIUS = 1.0, 75.0


def hand_costs(energy_local, energy_offload, cpu, candidate=None) -> SlotCosts:
    energy_offload = np.asarray(energy_offload, dtype=float)
    candidate = np.ones(energy_offload.shape, dtype=bool) if candidate is None else np.asarray(candidate)
    return SlotCosts(
        covered=candidate,
        energy_local=np.asarray(energy_local, dtype=float),
        energy_offload=energy_offload,
        cpu_frequency=np.asarray(cpu, dtype=float),
        candidate=candidate,
    )


def random_slot(seed: int, n_ues: int, n_uavs: int, f_max: float):
    """A slot on a 200 m square with a mix of empty, tiny and huge tasks so that V^max and f^max both bind."""
    rng = np.random.default_rng(seed)
    ue_xy, uav_xy = rng.uniform(0, 200, (n_ues, 2)), rng.uniform(0, 200, (n_uavs, 2))
    bits = rng.uniform(0, 50 * 8192, n_ues) * (rng.random(n_ues) > 0.1)
    cycles = rng.uniform(1e8, 4e10, n_ues) * (rng.random(n_ues) > 0.1)
    distance = np.linalg.norm(ue_xy[:, None] - uav_xy[None], axis=2)
    costs = slot_costs(
        distance, bits, cycles, coverage_radius=RADIUS, altitude=75.0, bandwidth=1e6, tx_power=0.1,
        alpha=3.244e8, t_max=T_MAX, kappa=1e-28, cpu_exponent=3.0, f_max=f_max,
    )  # fmt: skip
    return costs, distance


def assert_feasible(assignment, costs: SlotCosts, distance, v_max, f_max):
    """The constraints, checked from the raw arrays (eqs. 2, 3, 12, 22, 23)."""
    assert assignment.shape == (costs.n_ues,)
    assert np.all((assignment >= -1) & (assignment < costs.n_uavs))
    for j in range(costs.n_uavs):
        members = np.flatnonzero(assignment == j)
        assert len(members) <= v_max
        assert sum(costs.cpu_frequency[i, j] for i in members) <= f_max * (1 + 1e-12)
        assert np.all(distance[members, j] <= RADIUS)
        assert np.all(np.isfinite(costs.cpu_frequency[members, j]))  # the upload meets the deadline


slots = st.tuples(
    st.integers(0, 2**32 - 1),
    st.integers(1, 25),
    st.integers(1, 4),
    st.integers(1, 8),
    st.floats(1e10, 1.2e11),
)


@settings(max_examples=60, deadline=None)
@given(slots)
def test_matchings_respect_constraints_and_min_cost_beats_greedy(slot):
    seed, n_ues, n_uavs, v_max, f_max = slot
    costs, distance = random_slot(seed, n_ues, n_uavs, f_max)
    greedy = greedy_matching(costs, v_max, f_max)
    exact = min_cost_matching(costs, v_max, f_max)
    for assignment in (greedy, exact):
        assert_feasible(assignment, costs, distance, v_max, f_max)
    greedy_energy, exact_energy = costs.energies(greedy).sum(), costs.energies(exact).sum()
    assert exact_energy <= greedy_energy + 1e-6  # HiGHS's absolute MIP gap
    assert greedy_energy <= costs.energy_local.sum()


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 6), st.integers(1, 2), st.integers(1, 3), st.floats(1e10, 6e10))
def test_min_cost_equals_brute_force_optimum(seed, n_ues, n_uavs, v_max, f_max):
    """Enumerate every association (local or any UAV per UE) under the raw constraints; no candidate filter."""
    costs, distance = random_slot(seed, n_ues, n_uavs, f_max)
    best = costs.energy_local.sum()
    for choice in itertools.product(range(-1, n_uavs), repeat=n_ues):
        choice = np.array(choice)
        feasible = all(
            np.sum(choice == j) <= v_max
            and costs.cpu_frequency[choice == j, j].sum() <= f_max
            and np.all(distance[choice == j, j] <= RADIUS)
            for j in range(n_uavs)
        )
        if feasible:
            energy = sum(
                costs.energy_local[i] if choice[i] < 0 else costs.energy_offload[i, choice[i]] for i in range(n_ues)
            )
            best = min(best, energy)
    exact = costs.energies(min_cost_matching(costs, v_max, f_max)).sum()
    assert exact == pytest.approx(best, rel=1e-12, abs=1e-6)  # HiGHS stops at an absolute gap of 1e-6


def test_greedy_round_robin_with_switch():
    """Hand-run Algorithm 3: UE 0 first accepts UAV 0, then switches to UAV 1 (lower E^Tr); ties never switch.

    Lists by saving: UAV 0 -> [0, 1, 2], UAV 1 -> [0, 1, 2]. Round 1: UAV 0 takes UE 0, UAV 1 takes it over
    (0.5 < 1). Round 2: UAV 0 takes UE 1; UAV 1's offer to UE 1 is no better (1 = 1). Round 3: UAV 0 takes UE 2.
    """
    costs = hand_costs([10.0, 8.0, 6.0], [[1.0, 0.5], [1.0, 1.0], [1.0, 1.0]], np.ones((3, 2)))
    np.testing.assert_array_equal(greedy_matching(costs, v_max=2, f_max=10.0), [1, 0, 0])


def test_greedy_terminates_when_the_top_ue_does_not_fit():
    """With V^max = 1 the paper's loop (removal only when constraints hold) would spin forever on UE 2.

    Round 2: UAV 0 (freed by UE 0's switch) takes UE 1, UAV 1 is full for UE 1. Round 3: both full for UE 2.
    """
    costs = hand_costs([10.0, 8.0, 6.0], [[1.0, 0.5], [1.0, 1.0], [1.0, 1.0]], np.ones((3, 2)))
    np.testing.assert_array_equal(greedy_matching(costs, v_max=1, f_max=10.0), [1, 0, -1])


def test_min_cost_beats_greedy_on_a_knapsack_trap():
    """One UAV with f^max = 10: greedy takes the single largest saving (UE 0, 6 Hz) and then nothing fits;
    the optimum takes UEs 1 and 2 (5 + 5 Hz) and saves 16 J instead of 9 J."""
    costs = hand_costs([10.0, 9.0, 9.0], [[1.0], [1.0], [1.0]], [[6.0], [5.0], [5.0]])
    np.testing.assert_array_equal(greedy_matching(costs, v_max=5, f_max=10.0), [0, -1, -1])
    np.testing.assert_array_equal(min_cost_matching(costs, v_max=5, f_max=10.0), [-1, 0, 0])
    np.testing.assert_allclose(costs.energies(np.array([-1, 0, 0])), [10.0, 1.0, 1.0])


def test_min_cost_respects_v_max_and_skips_non_candidates():
    costs = hand_costs(
        [5.0, 4.0, 3.0, 2.0], [[0.1], [0.1], [0.1], [0.1]], np.ones((4, 1)), candidate=[[True], [True], [True], [False]]
    )
    np.testing.assert_array_equal(min_cost_matching(costs, v_max=2, f_max=100.0), [0, 0, -1, -1])
    empty = hand_costs([1.0, 1.0], [[0.1], [0.1]], np.ones((2, 1)), candidate=np.zeros((2, 1), dtype=bool))
    for matching in MATCHINGS.values():
        np.testing.assert_array_equal(matching(empty, 3, 100.0), [-1, -1])


def test_local_matching_offloads_nothing():
    costs, _ = random_slot(0, 10, 3, 1e11)
    np.testing.assert_array_equal(local_matching(costs, 30, 1e11), np.full(10, -1))
    assert set(MATCHINGS) == {"greedy", "min_cost", "local"}


def test_pairs_missing_the_deadline_are_never_offloaded():
    """With 10 kHz of bandwidth a 50 KB upload takes longer than T^max: f^C is infinite (eq. 27 has no solution)."""
    distance = np.zeros((2, 1))
    bits, cycles = np.array([50 * 8192.0, 100.0]), np.array([2e10, 2e10])
    costs = slot_costs(
        distance, bits, cycles, coverage_radius=RADIUS, altitude=75.0, bandwidth=1e4, tx_power=0.1,
        alpha=3.244e8, t_max=T_MAX, kappa=1e-28, cpu_exponent=3.0, f_max=1e11,
    )  # fmt: skip
    assert bits[0] / (1e4 * np.log2(1 + 3.244e8 * 0.1 / 75.0**2)) > T_MAX
    assert np.isinf(costs.cpu_frequency[0, 0]) and np.isfinite(costs.cpu_frequency[1, 0])
    for matching in MATCHINGS.values():
        assert matching(costs, 30, 1e11)[0] == -1
    assert greedy_matching(costs, 30, 1e11)[1] == 0


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 12), st.floats(0.5, 4.0))
def test_lone_uav_knapsack_equals_brute_force(seed, n_items, capacity_in_items):
    """One UAV, V^max not binding: the Pareto-set knapsack path; every subset is enumerated here."""
    rng = np.random.default_rng(seed)
    cpu = rng.uniform(1.0, 3.0, n_items)
    saving = rng.uniform(0.1, 1.0, n_items) * cpu**3
    f_max = capacity_in_items * 2.0
    costs = hand_costs(saving + 0.01, np.full((n_items, 1), 0.01), cpu[:, None])
    best = 0.0
    for mask in itertools.product([False, True], repeat=n_items):
        mask = np.array(mask)
        if cpu[mask].sum() <= f_max:
            best = max(best, saving[mask].sum())
    assignment = min_cost_matching(costs, v_max=n_items, f_max=f_max)
    assert cpu[assignment == 0].sum() <= f_max
    assert saving[assignment == 0].sum() == pytest.approx(best, rel=1e-12)
