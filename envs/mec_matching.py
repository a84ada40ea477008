"""Per-slot association and CPU allocation for the MEC env: the paper's "tool library" of matching solvers.

Each solver maps the :class:`~armait_envs.mec_model.SlotCosts` of one slot to an assignment array of shape (N,):
``-1`` means UE i computes locally (the paper's j = 0), ``j >= 0`` means it offloads to UAV j with the
deadline-tight CPU share f^C_ij of eq. (27). Every solver respects, per UAV j (eqs. 3, 12, 22, 23):

- at most ``v_max`` offloaded tasks (OFDM sub-carriers, V^max),
- sum of f^C_ij over its tasks <= ``f_max`` (computing capacity),
- only covered UEs (R_ij <= R^max) with a deadline-feasible upload (D_i / r_ij < T^max).

Solvers:

- :func:`greedy_matching`: Algorithm 3 of the TMC paper (the default, and what RAT and its baselines use);
  :func:`greedy_matching_batch` runs it on a batch of slots in compiled code (the batched env's).
- :func:`min_cost_matching`: the exact optimum of the slot's association problem, a mixed-integer linear program
  (scipy's HiGHS ``milp``). The f^max row is a knapsack constraint, so a slot-expanded
  ``linear_sum_assignment`` (which can only express the V^max count) cannot respect it; a MILP can.
- :func:`local_matching`: no offloading at all (the paper's Local Execution baseline).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numba
import numpy as np
from scipy.optimize import Bounds, LinearConstraint, milp
from scipy.sparse import csr_array, vstack
from scipy.sparse.csgraph import connected_components

from armait_envs.mec_model import SlotCosts

Matching = Callable[[SlotCosts, int, float], np.ndarray]
MAX_PARETO_ITEMS = 64
"""Largest lone-UAV knapsack solved by Pareto sets (their subsets are kept as 64-bit masks); larger ones use HiGHS."""


def local_matching(costs: SlotCosts, v_max: int, f_max: float) -> np.ndarray:
    """Every task runs locally (a_i0 = 1 for all i)."""
    return np.full(costs.n_ues, -1, dtype=np.int64)


def greedy_matching(costs: SlotCosts, v_max: int, f_max: float) -> np.ndarray:
    """The TMC paper's greedy matching (Algorithm 3), with the termination fix of the reference notes.

    1. UAV j lists the candidate UEs (covered, E^L_i > E^Tr_ij, f^C_ij <= f^max), largest saving E^L - E^Tr first.
    2. Round-robin over the UAVs (index order): UAV j proposes to the top UE of its list if one more task still
       fits its V^max and f^max given the current assignment.
    3. The UE accepts if it is unmatched or if E^Tr to UAV j is lower than to its current UAV, which then gets
       the UE's resources back.
    4. The top UE leaves UAV j's list **whether or not** the proposal was made (the paper removes it only in the
       constraints-met branch, which can loop forever). Stop when every list is empty; the rest run locally.
    """
    ue_of_pair, uav_of_pair = np.nonzero(costs.candidate)
    saving = costs.energy_local[ue_of_pair] - costs.energy_offload[ue_of_pair, uav_of_pair]
    # Every UAV's preference list, concatenated: by UAV, then largest saving first (ties: lower UE index first).
    order = np.lexsort((-saving, uav_of_pair))
    ue_of_pair, uav_of_pair = ue_of_pair[order], uav_of_pair[order]
    list_bounds = np.searchsorted(uav_of_pair, np.arange(costs.n_uavs + 1)).tolist()
    # Python scalars: the loop is sequential by nature and numpy scalar access would dominate its cost.
    ues = ue_of_pair.tolist()
    cpu = costs.cpu_frequency[ue_of_pair, uav_of_pair].tolist()
    energy_offload = costs.energy_offload[ue_of_pair, uav_of_pair].tolist()
    assignment = [-1] * costs.n_ues
    assigned_cpu = [0.0] * costs.n_ues
    assigned_energy = [0.0] * costs.n_ues
    members: list[list[int]] = [[] for _ in range(costs.n_uavs)]
    load = [0.0] * costs.n_uavs
    position = list_bounds[:-1]
    active = [j for j in range(costs.n_uavs) if position[j] < list_bounds[j + 1]]
    while active:
        still_active = []
        for j in active:
            pair = position[j]
            position[j] += 1
            ue = ues[pair]
            if len(members[j]) < v_max and load[j] + cpu[pair] <= f_max:
                current = assignment[ue]
                if current < 0 or energy_offload[pair] < assigned_energy[ue]:
                    if current >= 0:
                        members[current].remove(ue)
                        # Recomputed from A (not decremented) so switches never leave rounding drift behind.
                        load[current] = math.fsum(assigned_cpu[k] for k in members[current])
                    assignment[ue] = j
                    assigned_cpu[ue] = cpu[pair]
                    assigned_energy[ue] = energy_offload[pair]
                    members[j].append(ue)
                    load[j] += cpu[pair]
            if position[j] < list_bounds[j + 1]:
                still_active.append(j)
        active = still_active
    return np.asarray(assignment, dtype=np.int64)


def greedy_matching_batch(costs: SlotCosts, v_max: int, f_max: float) -> np.ndarray:
    """:func:`greedy_matching` for a batch of independent slots at once, ``costs`` of shapes (B, N, M).

    The same proposals in the same order, slot by slot in compiled code (:func:`_greedy_rounds`): the loop is
    sequential by nature, and as numpy steps over the batch it cost half of a ``MecVecEnv`` step. The only difference
    is arithmetic: a UAV's load drops by the CPU share it loses instead of being re-summed, so a proposal that fits
    f^max within about 1e-16 relative can differ (MecVecEnv's test compares with the single env).

    :return: assignments (B, N): ``-1`` local, ``j`` UAV j.
    """
    return _greedy_rounds(
        np.ascontiguousarray(costs.candidate, dtype=np.bool_),
        np.ascontiguousarray(costs.energy_local, dtype=np.float64),
        np.ascontiguousarray(costs.energy_offload, dtype=np.float64),
        np.ascontiguousarray(costs.cpu_frequency, dtype=np.float64),
        int(v_max),
        float(f_max),
    )


@numba.njit(cache=True)
def _greedy_rounds(
    candidate: np.ndarray,
    energy_local: np.ndarray,
    energy_offload: np.ndarray,
    cpu_frequency: np.ndarray,
    v_max: int,
    f_max: float,
) -> np.ndarray:
    """Algorithm 3 (with :func:`greedy_matching`'s termination fix) on each slot of a (B, N, M) batch."""
    batch, n_ues, n_uavs = candidate.shape
    assignment = np.full((batch, n_ues), -1, dtype=np.int64)
    lists = np.empty((n_uavs, n_ues), dtype=np.int64)
    lengths = np.zeros(n_uavs, dtype=np.int64)
    keys = np.empty(n_ues)
    assigned_cpu = np.zeros(n_ues)
    assigned_energy = np.zeros(n_ues)
    members = np.zeros(n_uavs, dtype=np.int64)
    load = np.zeros(n_uavs)
    for b in range(batch):
        longest = 0
        for j in range(n_uavs):
            # UAV j's list, largest saving first, ties by lower UE index: an insertion sort of the UEs taken in
            # index order (a list holds the few covered UEs, and the loop allocates nothing)
            length = 0
            for ue in range(n_ues):
                if not candidate[b, ue, j]:
                    continue
                key = energy_offload[b, ue, j] - energy_local[b, ue]
                slot = length
                while slot > 0 and keys[lists[j, slot - 1]] > key:
                    lists[j, slot] = lists[j, slot - 1]
                    slot -= 1
                lists[j, slot] = ue
                keys[ue] = key
                length += 1
            lengths[j] = length
            longest = max(longest, length)
            members[j] = 0
            load[j] = 0.0
        for position in range(longest):
            for j in range(n_uavs):  # round-robin: UAV j proposes to the next UE of its list
                if position >= lengths[j]:
                    continue
                ue = lists[j, position]
                cpu = cpu_frequency[b, ue, j]
                if members[j] >= v_max or load[j] + cpu > f_max:
                    continue
                current = assignment[b, ue]
                energy = energy_offload[b, ue, j]
                if current >= 0 and not energy < assigned_energy[ue]:
                    continue
                if current >= 0:
                    members[current] -= 1
                    load[current] -= assigned_cpu[ue]
                assignment[b, ue] = j
                assigned_cpu[ue] = cpu
                assigned_energy[ue] = energy
                members[j] += 1
                load[j] += cpu
    return assignment


def min_cost_matching(costs: SlotCosts, v_max: int, f_max: float, max_resolves: int = 8) -> np.ndarray:
    """Exact minimum-energy association of one slot (the slot's part of P1, eq. 24), solved as a MILP.

    Binary x_ij for each candidate pair; minimise sum x_ij (E^Tr_ij - E^L_i) subject to sum_j x_ij <= 1 (eq. 2),
    sum_i x_ij <= V^max (eq. 3) and sum_i f^C_ij x_ij <= f^max (eq. 23), with a zero relative MIP gap (optimal
    up to HiGHS's default absolute gap of 1e-6 J per slot; feasibility is exact).
    Non-candidate pairs are left out: they are out of coverage, infeasible, or cannot lower the energy.

    Exact speed-ups: UAVs that share no candidate UE are solved as separate problems; a group whose UAVs can
    each take all of their candidates at once needs no search (every UE goes to its cheapest UAV); a lone UAV
    whose V^max cannot bind is a plain 0-1 knapsack, solved by :func:`_pareto_knapsack` (HiGHS can need thousands
    of branch-and-bound nodes on these subset-sum-like knapsacks).

    :param max_resolves: how many capacity-tightened re-solves to allow (see :func:`_solve_coupled_uavs`).
    """
    assignment = np.full(costs.n_ues, -1, dtype=np.int64)
    candidate = costs.candidate
    shares_a_ue = csr_array(candidate.T.astype(np.int64) @ candidate.astype(np.int64))
    n_groups, group_of_uav = connected_components(shares_a_ue, directed=False)
    for group in range(n_groups):
        uavs = np.flatnonzero(group_of_uav == group)
        ue, column = np.nonzero(candidate[:, uavs])
        if ue.size == 0:
            continue
        uav = uavs[column]
        cpu = costs.cpu_frequency[ue, uav]
        objective = costs.energy_offload[ue, uav] - costs.energy_local[ue]
        counts = np.bincount(uav, minlength=costs.n_uavs)
        loads = np.bincount(uav, weights=cpu, minlength=costs.n_uavs)
        if np.all(counts <= v_max) and np.all(loads <= f_max):
            by_ue_then_cost = np.lexsort((objective, ue))
            _, first = np.unique(ue[by_ue_then_cost], return_index=True)
            chosen = np.zeros(ue.size, dtype=bool)
            chosen[by_ue_then_cost[first]] = True
        elif uavs.size == 1 and ue.size <= min(v_max, MAX_PARETO_ITEMS):
            chosen = _pareto_knapsack(-objective, cpu, f_max)
        else:
            chosen = _solve_coupled_uavs(ue, uav, objective, cpu, counts, loads, v_max, f_max, max_resolves)
        assignment[ue[chosen]] = uav[chosen]
    return assignment


def _pareto_knapsack(profit: np.ndarray, weight: np.ndarray, capacity: float) -> np.ndarray:
    """Exact 0-1 knapsack (max profit, total weight <= capacity) by Nemhauser-Ullmann Pareto sets.

    After item k the states are every subset of items 0..k that no other subset beats in both weight and profit;
    the optimum is among them. Each state carries its subset as a bit mask, hence at most 64 items.
    """
    weights, profits = np.zeros(1), np.zeros(1)
    subsets = np.zeros(1, dtype=np.uint64)
    for k in range(profit.size):
        fits = weights + weight[k] <= capacity
        weights = np.concatenate([weights, weights[fits] + weight[k]])
        profits = np.concatenate([profits, profits[fits] + profit[k]])
        subsets = np.concatenate([subsets, subsets[fits] | (np.uint64(1) << np.uint64(k))])
        by_weight = np.lexsort((-profits, weights))  # lightest first, the best profit first among equal weights
        weights, profits, subsets = weights[by_weight], profits[by_weight], subsets[by_weight]
        best_lighter = np.maximum.accumulate(profits)
        pareto = np.concatenate([[True], profits[1:] > best_lighter[:-1]])
        weights, profits, subsets = weights[pareto], profits[pareto], subsets[pareto]
    best = subsets[np.argmax(profits)]
    return (best >> np.arange(profit.size, dtype=np.uint64)) & np.uint64(1) == 1


def _solve_coupled_uavs(
    ue: np.ndarray,
    uav: np.ndarray,
    objective: np.ndarray,
    cpu: np.ndarray,
    counts: np.ndarray,
    loads: np.ndarray,
    v_max: int,
    f_max: float,
    max_resolves: int,
) -> np.ndarray:
    """HiGHS MILP over candidate pairs (ue[k], uav[k]); returns the chosen-pair mask.

    Rows that cannot bind are left out (a UE with one pair, a UAV whose candidates all fit). HiGHS accepts a tiny
    feasibility tolerance on the capacity rows, so the rounded solution is checked exactly; a UAV found over f^max
    gets its row tightened by the overshoot and the MILP is solved again. Presolve is off: it is slower on these
    small models and triggers most of the stray debug lines HiGHS 1.12 prints to stdout (ERGO-Code/HiGHS#2783).
    """
    n_pairs = ue.size
    pairs = np.arange(n_pairs)
    shared_ue = np.bincount(ue)[ue] > 1
    ue_row = np.unique(ue[shared_ue], return_inverse=True)[1]
    count_uavs = np.flatnonzero(counts > v_max)
    load_uavs = np.flatnonzero(loads > f_max)
    count_row = np.searchsorted(count_uavs, uav)
    load_row = np.searchsorted(load_uavs, uav)
    in_count, in_load = np.isin(uav, count_uavs), np.isin(uav, load_uavs)
    n_ue_rows = int(ue_row.max()) + 1 if shared_ue.any() else 0
    rows = [
        csr_array((np.ones(shared_ue.sum()), (ue_row, pairs[shared_ue])), shape=(n_ue_rows, n_pairs)),
        csr_array((np.ones(in_count.sum()), (count_row[in_count], pairs[in_count])), shape=(count_uavs.size, n_pairs)),
        # Capacity rows scaled by f^max so HiGHS works with O(1) coefficients.
        csr_array((cpu[in_load] / f_max, (load_row[in_load], pairs[in_load])), shape=(load_uavs.size, n_pairs)),
    ]
    matrix = vstack(rows).tocsr()
    capacity = np.ones(load_uavs.size)
    for _ in range(max_resolves):
        upper = np.concatenate([np.ones(n_ue_rows), np.full(count_uavs.size, float(v_max)), capacity])
        result = milp(
            objective,
            integrality=np.ones(n_pairs),
            bounds=Bounds(0.0, 1.0),
            constraints=LinearConstraint(matrix, -np.inf, upper),
            options={"mip_rel_gap": 0.0, "presolve": False},
        )
        if result.x is None:
            raise RuntimeError(f"min_cost_matching: HiGHS found no solution ({result.message})")
        chosen = result.x > 0.5
        load = np.bincount(load_row[chosen & in_load], weights=cpu[chosen & in_load], minlength=load_uavs.size)
        over = load > f_max
        if not over.any():
            return chosen
        capacity[over] -= (load[over] - f_max) / f_max + 1e-12
    raise RuntimeError(f"min_cost_matching: capacity still exceeded after {max_resolves} re-solves")


MATCHINGS: dict[str, Matching] = {
    "greedy": greedy_matching,
    "min_cost": min_cost_matching,
    "local": local_matching,
}
"""Association solvers by the name the env's ``matching`` argument takes."""
