"""Per-slot association and CPU allocation for the MEC env: the paper's "tool library" of matching solvers.

Each solver maps the :class:`~envs.mec_model.SlotCosts` of one slot to an assignment array of shape (N,):
``-1`` means UE i computes locally (the paper's j = 0), ``j >= 0`` means it offloads to UAV j with the
deadline-tight CPU share f^C_ij of eq. (27). Every solver respects, per UAV j (eqs. 3, 12, 22, 23):

- at most ``v_max`` offloaded tasks (OFDM sub-carriers, V^max),
- sum of f^C_ij over its tasks <= ``f_max`` (computing capacity),
- only covered UEs (R_ij <= R^max) with a deadline-feasible upload (D_i / r_ij < T^max).

Solvers:

- :func:`greedy_matching`: Algorithm 3 of the TMC paper (the default, and what RAT and its baselines use).
- :func:`min_cost_matching`: the exact optimum of the slot's association problem, a mixed-integer linear program
  (scipy's HiGHS ``milp``). The f^max row is a knapsack constraint, so a slot-expanded
  ``linear_sum_assignment`` (which can only express the V^max count) cannot respect it; a MILP can.
- :func:`local_matching`: no offloading at all (the paper's Local Execution baseline).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy.optimize import Bounds, LinearConstraint, milp
from scipy.sparse import csr_array, vstack

from envs.mec_model import SlotCosts

Matching = Callable[[SlotCosts, int, float], np.ndarray]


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
    saving = costs.energy_local[:, None] - costs.energy_offload
    preferences: list[list[int]] = []
    for j in range(costs.n_uavs):
        ues = np.flatnonzero(costs.candidate[:, j])
        preferences.append(ues[np.argsort(-saving[ues, j], kind="stable")].tolist())
    # Python scalars: the loop is sequential by nature and numpy scalar access would dominate its cost.
    energy_offload = costs.energy_offload.tolist()
    cpu = costs.cpu_frequency.tolist()
    assignment = [-1] * costs.n_ues
    members: list[list[int]] = [[] for _ in range(costs.n_uavs)]
    load = [0.0] * costs.n_uavs
    position = [0] * costs.n_uavs
    active = [j for j in range(costs.n_uavs) if preferences[j]]
    while active:
        still_active = []
        for j in active:
            ue = preferences[j][position[j]]
            position[j] += 1
            if len(members[j]) < v_max and load[j] + cpu[ue][j] <= f_max:
                current = assignment[ue]
                if current < 0 or energy_offload[ue][j] < energy_offload[ue][current]:
                    if current >= 0:
                        members[current].remove(ue)
                        # Recomputed from A (not decremented) so switches never leave rounding drift behind.
                        load[current] = math.fsum(cpu[k][current] for k in members[current])
                    assignment[ue] = j
                    members[j].append(ue)
                    load[j] += cpu[ue][j]
            if position[j] < len(preferences[j]):
                still_active.append(j)
        active = still_active
    return np.asarray(assignment, dtype=np.int64)


def min_cost_matching(costs: SlotCosts, v_max: int, f_max: float, max_resolves: int = 8) -> np.ndarray:
    """Exact minimum-energy association of one slot (the slot's part of P1, eq. 24), solved as a MILP.

    Binary x_ij for each candidate pair; minimise sum x_ij (E^Tr_ij - E^L_i) subject to sum_j x_ij <= 1 (eq. 2),
    sum_i x_ij <= V^max (eq. 3) and sum_i f^C_ij x_ij <= f^max (eq. 23), with a zero relative MIP gap.
    Non-candidate pairs are left out: they are out of coverage, infeasible, or cannot lower the energy.

    HiGHS accepts a tiny feasibility tolerance on the capacity row, so the rounded solution is checked exactly;
    a UAV found over f^max gets its capacity row tightened by the overshoot and the MILP is solved again.

    :param max_resolves: how many tightened re-solves to allow before giving up (one is always enough in practice).
    """
    ue, uav = np.nonzero(costs.candidate)
    assignment = np.full(costs.n_ues, -1, dtype=np.int64)
    if ue.size == 0:
        return assignment
    n_pairs = ue.size
    pairs = np.arange(n_pairs)
    cpu = costs.cpu_frequency[ue, uav]
    objective = costs.energy_offload[ue, uav] - costs.energy_local[ue]
    one_task_per_ue = csr_array((np.ones(n_pairs), (ue, pairs)), shape=(costs.n_ues, n_pairs))
    tasks_per_uav = csr_array((np.ones(n_pairs), (uav, pairs)), shape=(costs.n_uavs, n_pairs))
    # Capacity row scaled by f^max so HiGHS works with O(1) coefficients.
    load_per_uav = csr_array((cpu / f_max, (uav, pairs)), shape=(costs.n_uavs, n_pairs))
    matrix = vstack([one_task_per_ue, tasks_per_uav, load_per_uav]).tocsr()
    capacity = np.ones(costs.n_uavs)
    for _ in range(max_resolves):
        upper = np.concatenate([np.ones(costs.n_ues), np.full(costs.n_uavs, float(v_max)), capacity])
        result = milp(
            objective,
            integrality=np.ones(n_pairs),
            bounds=Bounds(0.0, 1.0),
            constraints=LinearConstraint(matrix, -np.inf, upper),
            options={"mip_rel_gap": 0.0},
        )
        if result.x is None:
            raise RuntimeError(f"min_cost_matching: HiGHS found no solution ({result.message})")
        chosen = result.x > 0.5
        load = np.bincount(uav[chosen], weights=cpu[chosen], minlength=costs.n_uavs)
        over = load > f_max
        if not over.any():
            assignment[ue[chosen]] = uav[chosen]
            return assignment
        capacity[over] -= (load[over] - f_max) / f_max + 1e-12
    raise RuntimeError(f"min_cost_matching: capacity still exceeded after {max_resolves} re-solves")


MATCHINGS: dict[str, Matching] = {
    "greedy": greedy_matching,
    "min_cost": min_cost_matching,
    "local": local_matching,
}
"""Association solvers by the name the env's ``matching`` argument takes."""
