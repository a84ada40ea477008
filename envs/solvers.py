"""Classical route solvers for ``armait/UavDataCollection-v0`` behind the :class:`armait_envs.baselines.RouteSolver`
interface.

- :class:`PyVrpSolver`: PyVRP's iterated local search (PyVRP 0.14's ``pyvrp.solve``), the near-optimal anchor.
  Energy is PyVRP's duration: edge
  duration = flight energy, client service duration = hover energy, shift duration = battery, unit duration cost.
- :class:`GreedySolver`: every UAV in turn flies to its nearest feasible device (four interleaved tours at M = 4).
- :class:`NearestSolver`: single-tour nearest neighbour: one UAV flies to its nearest feasible device until battery
  or storage sends it home, then the next one takes off.
- :class:`SavingsSolver`: Clarke-Wright savings (OR-Tools' parallel savings construction, no search after it) under
  the battery and storage limits.
- :class:`SweepSolver`: cluster first (angular sectors around the depot with equal data), route second (nearest
  neighbour inside each sector): one sector per UAV (``sweep``), or one per tour the data needs (``sweep-tours``, the
  partition the learned planner decomposes large instances with, :mod:`armait.decomposition`).
- :class:`WarmStartPyVrp`: PyVRP's search started from other solvers' best plan, construction and search within one
  wall-time budget (``pyvrp-warm``: from savings and sweep-tours).
- :class:`LocalSearchPolish`: any solver's plan, improved by one descent of PyVRP's local search
  (:class:`RoutePolisher`; named ``base.name + "+ls"``).

The greedy, nearest and sweep solvers drive a private copy of the environment, so feasibility comes from the env's
own mask; PyVRP and OR-Tools see the same integer model of the instance (:func:`integer_model`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from armait_envs.baselines import RouteSolver
from armait_envs.data_collection import UavDataCollectionEnv
from armait_envs.sectors import sweep_sectors, tours_for_data

#: PyVRP works in integers: energies in millijoules, data in kilobytes-ish (1e-3 MB) units.
ENERGY_UNIT_J = 1e-3
DATA_UNIT_MB = 1e-3
#: Rows of the flight-energy matrix computed at once by :func:`integer_model`.
MODEL_ROW_BLOCK = 512
#: The most energy units (:data:`ENERGY_UNIT_J`) a plan of an integer model may fly, and data units
#: (:data:`DATA_UNIT_MB`) its devices may hold: 1e10 J and 1e10 MB. PyVRP and OR-Tools add these in int64 (at most
#: 9.2e18) and PyVRP multiplies an excess over a limit by a penalty of up to 1e5, so 1e13 keeps every sum exact.
MAX_MODEL_UNITS = 10**13
#: PyVRP's granular neighbourhood: each client's nearest clients by proximity (PyVRP's own default).
NEIGHBOURS = 50
#: The most neighbours a client is given (:func:`neighbourhood`): the local search evaluates N times as many moves.
MAX_NEIGHBOURS = 500


def tours_needed(instance: dict[str, np.ndarray], env: UavDataCollectionEnv) -> int:
    """Tours the instance's data needs when each fills at most :data:`armait_envs.sectors.TOUR_FILL` of a UAV's storage
    (a lower bound on the routes of a complete plan, up to that slack; battery limits can add more)."""
    return tours_for_data(float(np.sum(instance["data_mb"])), float(env.config["storage_mb"]))


@dataclass(frozen=True)
class IntegerModel:
    """An instance in the integer units PyVRP and OR-Tools work in (location 0 is the depot, i + 1 is device i).

    Energies are rounded up and the limits down, so a plan feasible here is feasible in the env's float arithmetic.

    :param flight: (N + 1, N + 1) flight energy of each edge, with the take-off climb on edges leaving the depot and
        the landing descent on edges entering it (``ENERGY_UNIT_J``)
    :param hover: (N,) hover energy of charging and collecting at each device
    :param demand: (N,) data of each device (``DATA_UNIT_MB``)
    :param storage: a UAV's storage; ``battery``: its battery
    :param prize: the env's penalty for a device left uncollected
    """

    flight: np.ndarray
    hover: np.ndarray
    demand: np.ndarray
    storage: int
    battery: int
    prize: int


def model_bounds(instance: dict[str, np.ndarray], env: UavDataCollectionEnv) -> tuple[float, float]:
    """The most energy and data units (:data:`ENERGY_UNIT_J`, :data:`DATA_UNIT_MB`) any plan of ``instance`` holds in
    its integer model, checked against :data:`MAX_MODEL_UNITS` before anything is scaled to integers.

    A plan flies at most N + M edges (each device once, each UAV's take-off and landing), each no longer than the
    diagonal of the instance's bounding box, and hovers at most once at every device.

    :param instance: a validated instance
    :param env: the env whose constants price it
    :return: (energy units, data units) of those upper bounds, each rounded up unit by unit as the model rounds
    :raises ValueError: naming the constants and values that put a plan beyond the bound (finite but absurd values,
        1e300 among them, used to overflow inside PyVRP and OR-Tools)
    """
    config, model = env.config, env.model
    xy = np.vstack([instance["depot_xy"], instance["devices_xy"]])
    span = float(np.linalg.norm(xy.max(axis=0) - xy.min(axis=0)))
    edge_j = float(model.flight_j(span)) + model.climb_j
    hover_j = model.hover_j(instance["data_mb"])
    n_devices = len(instance["data_mb"])
    energy = (n_devices + env.n_uavs) * (edge_j / ENERGY_UNIT_J + 1.0) + float(np.sum(hover_j / ENERGY_UNIT_J + 1.0))
    data = float(np.sum(instance["data_mb"] / DATA_UNIT_MB + 1.0))
    limit_j, limit_mb = MAX_MODEL_UNITS * ENERGY_UNIT_J, MAX_MODEL_UNITS * DATA_UNIT_MB
    if not energy <= MAX_MODEL_UNITS:  # also NaN
        constants = ", ".join(
            f"{name}={config[name]!r}"
            for name in ("speed_mps", "flight_power_w", "height_m", "hover_power_w", "upload_rate_kbps")
        )
        raise ValueError(
            f"a plan of this instance may need {energy * ENERGY_UNIT_J:.3g} J, beyond the {limit_j:.3g} J the "
            f"solvers' integer model holds: lower the constants (area span {span:.6g} m, largest data_mb "
            f"{float(np.max(instance['data_mb'])):.6g}, n_devices={n_devices}, {constants})"
        )
    if not data <= MAX_MODEL_UNITS:
        raise ValueError(
            f"the devices hold {data * DATA_UNIT_MB:.3g} MB in all, beyond the {limit_mb:.3g} MB the solvers' integer "
            f"model holds: lower data_mb (largest {float(np.max(instance['data_mb'])):.6g})"
        )
    return energy, data


def integer_model(instance: dict[str, np.ndarray], env: UavDataCollectionEnv) -> IntegerModel:
    """The env's energy model of ``instance`` in integer units.

    A limit or prize beyond the model's range is capped where it can no longer bind (:func:`model_bounds`), which
    changes neither which plans are feasible nor which is best: a battery above the energy of every plan never runs
    out, a storage above all the data never fills, and a prize above that energy still makes every device that can
    be collected worth collecting. Values within the range are used as they are.

    :raises ValueError: from :func:`model_bounds`, naming the constants of an instance beyond the model's range
    """
    energy_bound, data_bound = model_bounds(instance, env)
    model = env.model
    xy = np.vstack([instance["depot_xy"], instance["devices_xy"]])
    flight = np.empty((len(xy), len(xy)), dtype=np.int64)
    # A block of rows at a time: at N = 10,000 the float intermediates of the whole matrix would take 4 GB.
    for start in range(0, len(xy), MODEL_ROW_BLOCK):
        rows = np.arange(start, min(start + MODEL_ROW_BLOCK, len(xy)))
        energy = model.flight_j(np.linalg.norm(xy[rows, None, :] - xy[None, :, :], axis=2))
        energy[rows == 0, 1:] += model.climb_j  # take-off climb on edges leaving the depot
        energy[rows != 0, 0] += model.climb_j  # landing descent on edges entering it
        flight[rows] = np.ceil(energy / ENERGY_UNIT_J)
    np.fill_diagonal(flight, 0)
    return IntegerModel(
        flight=flight,
        hover=np.ceil(model.hover_j(instance["data_mb"]) / ENERGY_UNIT_J).astype(np.int64),
        demand=np.ceil(instance["data_mb"] / DATA_UNIT_MB).astype(np.int64),
        storage=_capped(float(env.config["storage_mb"]) / DATA_UNIT_MB, math.floor, MAX_MODEL_UNITS, data_bound),
        battery=_capped(env.battery_j / ENERGY_UNIT_J, math.floor, MAX_MODEL_UNITS, energy_bound),
        # every uncollected device's prize is summed: N of them must stay in range too. Capped at the most the model
        # holds, not just above the plan bound: PyVRP's search balances its penalties against the prizes, and a
        # prize barely above every plan's energy found fewer devices in a short search than a huge one
        prize=_capped(
            env.uncollected_penalty_j / ENERGY_UNIT_J,
            math.ceil,
            MAX_MODEL_UNITS // len(xy),
            max(MAX_MODEL_UNITS // len(xy), energy_bound + 1),
        ),
    )


def _capped(units: float, rounding: Callable[[float], int], limit: int, cap: float) -> int:
    """``units`` rounded, or, beyond ``limit``, the smaller ``ceil(cap)``, where ``cap`` is at least what any plan
    uses: a limit capped there binds no plan and a prize capped there still outweighs any plan's energy.

    :param units: the value in model units
    :param rounding: ``math.floor`` for a limit, ``math.ceil`` for a cost
    :param limit: the largest value kept as it is
    :param cap: the value beyond ``limit``, at least the most any plan uses (:func:`model_bounds`)
    """
    return int(rounding(units)) if units <= limit else int(min(math.ceil(cap), rounding(units)))


def neighbourhood(instance: dict[str, np.ndarray]) -> object:
    """PyVRP's granular neighbourhood for ``instance``: each client's :data:`NEIGHBOURS` nearest, and, where devices
    share one point, room for every twin of the largest such group as well (at most :data:`MAX_NEIGHBOURS`).

    Twins are all at proximity 0 of each other, so the nearest 50 of 99 twins are an arbitrary half: the one move
    that merges two tours at the point (the last twin of one tour next to a twin ending the other) was then never
    tried, and on 100 devices at one point PyVRP kept two tours where one suffices (47 % more energy).

    :param instance: a validated instance
    :return: a ``pyvrp.search.NeighbourhoodParams``
    """
    from pyvrp.search import NeighbourhoodParams

    _, counts = np.unique(instance["devices_xy"], axis=0, return_counts=True)
    twins = int(counts.max()) - 1
    return NeighbourhoodParams(num_neighbours=min(MAX_NEIGHBOURS, NEIGHBOURS + twins) if twins else NEIGHBOURS)


def _private_env(env: UavDataCollectionEnv) -> UavDataCollectionEnv:
    return UavDataCollectionEnv(construction="parallel", **env.config)


def _drive(
    env: UavDataCollectionEnv,
    instance: dict[str, np.ndarray],
    choose: Callable[[UavDataCollectionEnv, int, np.ndarray], int],
) -> list[list[int]]:
    """Fly a private env copy, asking ``choose(env, uav, allowed_devices)`` for each active UAV's next device."""
    sim = _private_env(env)
    sim.reset(options={"instance": instance})
    terminated = False
    while not terminated:
        action = np.zeros(sim.n_uavs, dtype=np.int64)
        taken: set[int] = set()
        for uav in np.flatnonzero(sim.active):
            allowed = np.flatnonzero(sim._mask[uav, 1 : sim.n_devices + 1])
            allowed = allowed[~np.isin(allowed, list(taken))] if taken else allowed
            if len(allowed):
                device = int(choose(sim, int(uav), allowed))
                if device >= 0:
                    taken.add(device)
                    action[uav] = device + 1
        _, _, terminated, _, _ = sim.step(action)
    return [list(route) for route in sim.routes]


class GreedySolver(RouteSolver):
    """Four interleaved nearest-neighbour tours (``greedy4``): each step, each UAV (in index order) takes the closest
    device it can still serve and return from; a UAV with nothing feasible flies home. All UAVs fly at once, so the
    tours cross; ``nearest`` is the single-tour nearest neighbour a routing reader expects."""

    name = "greedy4"

    def solve(self, instance, env, seed=None):
        def nearest(sim: UavDataCollectionEnv, uav: int, allowed: np.ndarray) -> int:
            dist = np.linalg.norm(sim.devices_xy[allowed] - sim.uav_xy[uav], axis=1)
            return int(allowed[np.argmin(dist)])

        return _drive(env, env.validate_instance(instance), nearest)


class NearestSolver(RouteSolver):
    """Single-tour nearest neighbour: the current UAV flies to the closest device it can still serve and return from;
    when none is left (battery or storage), it flies home and the next UAV takes off (the sequential env's order)."""

    name = "nearest"

    def solve(self, instance, env, seed=None):
        sim = UavDataCollectionEnv(construction="sequential", **env.config)
        sim.reset(options={"instance": env.validate_instance(instance)})
        terminated = truncated = False
        while not (terminated or truncated):
            allowed = np.flatnonzero(sim.action_masks()[1 : sim.n_devices + 1])
            action = 0
            if len(allowed):
                dist = np.linalg.norm(sim.devices_xy[allowed] - sim.uav_xy[min(sim.current, sim.n_uavs - 1)], axis=1)
                action = int(allowed[np.argmin(dist)]) + 1
            _, _, terminated, truncated, _ = sim.step(action)
        return [list(route) for route in sim.routes]


class SavingsSolver(RouteSolver):
    """Clarke-Wright savings: from one route per device, merge the route ends whose join saves the most energy while
    the storage and battery limits hold (OR-Tools' ``PARALLEL_SAVINGS`` first solution, stopped there: no local
    search). At most ``n_uavs`` routes; a device that fits none is left uncollected (its env penalty is its cost in
    the model). Deterministic."""

    name = "savings"

    def solve(self, instance, env, seed=None):
        from ortools.constraint_solver import pywrapcp, routing_enums_pb2

        ints = integer_model(env.validate_instance(instance), env)
        n_locations = len(ints.flight)
        manager = pywrapcp.RoutingIndexManager(n_locations, env.n_uavs, 0)
        routing = pywrapcp.RoutingModel(manager)
        # An edge costs its flight plus the hover at the device it leaves, so a route's cost is its energy.
        transit = ints.flight + np.concatenate([[0], ints.hover])[:, None]
        energy = routing.RegisterTransitMatrix(transit.tolist())
        routing.SetArcCostEvaluatorOfAllVehicles(energy)
        routing.AddDimension(energy, 0, ints.battery, True, "battery")
        demand = routing.RegisterUnaryTransitVector([0, *map(int, ints.demand)])
        routing.AddDimension(demand, 0, ints.storage, True, "storage")
        for node in range(1, n_locations):
            routing.AddDisjunction([manager.NodeToIndex(node)], ints.prize)
        parameters = pywrapcp.DefaultRoutingSearchParameters()
        parameters.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PARALLEL_SAVINGS
        parameters.solution_limit = 1
        solution = routing.SolveWithParameters(parameters)
        if solution is None:
            raise RuntimeError(f"OR-Tools found no savings plan (status {routing.status()})")
        routes = []
        for uav in range(env.n_uavs):
            route, index = [], solution.Value(routing.NextVar(routing.Start(uav)))
            while not routing.IsEnd(index):
                route.append(manager.IndexToNode(index) - 1)
                index = solution.Value(routing.NextVar(index))
            routes.append(route)
        return routes


class SweepSolver(RouteSolver):
    """Cluster first, route second: sort devices by polar angle around the depot, cut the circle into sectors holding
    equal data (:func:`sweep_sectors`), and let UAV k visit sector k's devices in nearest-neighbour order while the
    mask allows (devices it cannot serve stay uncollected).

    :param start_angle: angle (rad) of the first sector boundary.
    :param per_tour: cut one sector per tour the data needs (:func:`tours_needed`, at most one per UAV; named
        ``sweep-tours``) instead of one per UAV (``sweep``). With more UAVs than tours, ``sweep`` flies every UAV
        and ``sweep-tours`` only as many as the data needs.
    """

    name = "sweep"

    def __init__(self, start_angle: float = 0.0, per_tour: bool = False) -> None:
        self.start_angle = float(start_angle)
        self.per_tour = bool(per_tour)
        if per_tour:
            self.name = "sweep-tours"

    def sectors(self, instance: dict[str, np.ndarray], env: UavDataCollectionEnv) -> np.ndarray:
        """Sector (UAV) index of every device."""
        n_sectors = min(env.n_uavs, tours_needed(instance, env)) if self.per_tour else env.n_uavs
        return sweep_sectors(instance, n_sectors, self.start_angle)

    def solve(self, instance, env, seed=None):
        instance = env.validate_instance(instance)
        sector = self.sectors(instance, env)

        def nearest_in_sector(sim: UavDataCollectionEnv, uav: int, allowed: np.ndarray) -> int:
            own = allowed[sector[allowed] == uav]
            if not len(own):
                return -1
            dist = np.linalg.norm(sim.devices_xy[own] - sim.uav_xy[uav], axis=1)
            return int(own[np.argmin(dist)])

        return _drive(env, instance, nearest_in_sector)


class PyVrpSolver(RouteSolver):
    """Energy-minimising routes by PyVRP's iterated local search (``pyvrp.solve``) under the storage and battery
    limits.

    Every device is an optional client whose prize is the env's uncollected penalty, so an infeasible instance still
    yields the best partial plan. Durations are rounded up and limits down, so a PyVRP-feasible plan is feasible in the
    env's float arithmetic.

    :param time_limit_s: wall-clock budget of the search.
    :param no_improvement: also stop after this many iterations without improvement (``None``: time limit only).
    """

    name = "pyvrp"

    def __init__(self, time_limit_s: float = 2.0, no_improvement: int | None = None) -> None:
        if not time_limit_s > 0:
            raise ValueError(f"time_limit_s must be > 0, got {time_limit_s!r}")
        self.time_limit_s = float(time_limit_s)
        self.no_improvement = no_improvement
        self.last_energy_j: float | None = None

    def problem_data(self, instance: dict[str, np.ndarray], env: UavDataCollectionEnv):
        """The PyVRP ``ProblemData`` of an instance: location 0 is the depot, location i + 1 is device i."""
        import pyvrp

        ints = integer_model(instance, env)
        xy = np.vstack([instance["depot_xy"], instance["devices_xy"]])
        locations = [pyvrp.Location(float(x), float(y)) for x, y in xy]
        clients = [
            pyvrp.Client(i + 1, delivery=[int(demand)], service_duration=int(hover), prize=ints.prize, required=False)
            for i, (demand, hover) in enumerate(zip(ints.demand, ints.hover, strict=True))
        ]
        vehicle = pyvrp.VehicleType(
            num_available=env.n_uavs,
            capacity=[ints.storage],
            shift_duration=ints.battery,
            unit_distance_cost=0,
            unit_duration_cost=1,
        )
        return pyvrp.ProblemData(
            locations, clients, [pyvrp.Depot(0)], [vehicle], [np.zeros_like(ints.flight)], [ints.flight]
        )

    def solve(self, instance, env, seed=None):
        from pyvrp.stop import MaxRuntime

        return self.search(env.validate_instance(instance), env, MaxRuntime(self.time_limit_s), seed)

    def search(
        self,
        instance: dict[str, np.ndarray],
        env: UavDataCollectionEnv,
        stop: Callable[[float], bool],
        seed: int | None = None,
        initial_routes: list[list[int]] | None = None,
        data: Any = None,
    ) -> list[list[int]]:
        """PyVRP's search on a validated instance until ``stop`` (a PyVRP stopping criterion), from a random start
        or, warm, from ``initial_routes`` (device indices per UAV; a plan that leaves devices out is a valid start).

        :param data: the instance's :meth:`problem_data`, when the caller built it already
        :return: the best plan found, device indices per UAV
        """
        import pyvrp
        from pyvrp.stop import MultipleCriteria, NoImprovement

        if self.no_improvement is not None:
            stop = MultipleCriteria([stop, NoImprovement(self.no_improvement)])
        data = self.problem_data(instance, env) if data is None else data
        initial = None
        if initial_routes is not None:
            initial = pyvrp.Solution(data, [[int(device) for device in route] for route in initial_routes if route])
        params = pyvrp.SolveParams(neighbourhood=neighbourhood(instance))
        result = pyvrp.solve(data, stop, seed=0 if seed is None else int(seed), initial_solution=initial, params=params)
        routes = [[activity.idx for activity in route if activity.is_client()] for route in result.best.routes()]
        self.last_energy_j = sum(route.duration() for route in result.best.routes()) * ENERGY_UNIT_J
        return routes


class Deadline:
    """A PyVRP stopping criterion that stops at a fixed ``time.perf_counter()`` value, so that a whole solve, model
    building and neighbour computation included, ends by it (PyVRP's ``MaxRuntime`` starts its clock only once the
    search loop begins)."""

    def __init__(self, deadline: float) -> None:
        self.deadline = float(deadline)

    def __call__(self, best_cost: float) -> bool:
        return time.perf_counter() >= self.deadline


#: The least share of a warm start's budget left after construction for which PyVRP's search is started.
SEARCH_MIN_SHARE = 0.1


class WarmStartPyVrp(RouteSolver):
    """PyVRP's search started from the cheapest plan of some starter solvers, all within one time budget.

    The starters' plans are built and priced by the env, the cheapest one starts PyVRP's iterated local search, and
    the search stops at the deadline (:class:`Deadline`): the whole call, construction included, takes
    ``time_limit_s`` plus at most one search iteration. The env prices PyVRP's result too, and the cheaper plan of
    the two is returned, so the warm start never makes its starting plan worse.

    PyVRP's set-up inside its solve (its neighbourhoods and the first descent from the start) takes about as long as
    building its model of the instance, seconds at N = 2,000. So the search is skipped, and the starting plan
    returned, when less than :data:`SEARCH_MIN_SHARE` of the budget is left after construction, or less than the
    model took to build once it is built: such a search could only run past the budget.

    :param starters: the solvers whose best plan starts the search (``pyvrp-warm``: savings and sweep-tours; the
        anytime ``learned+pyvrp``: the learned planner with its local search)
    :param time_limit_s: the whole call's budget
    :param name: the solver's name
    """

    name = "pyvrp-warm"

    def __init__(self, starters: list[RouteSolver], time_limit_s: float, name: str = "pyvrp-warm") -> None:
        if not starters:
            raise ValueError("starters must name at least one solver")
        if not time_limit_s > 0 or not math.isfinite(time_limit_s):
            raise ValueError(f"time_limit_s must be a finite number > 0, got {time_limit_s!r}")
        self.starters = list(starters)
        self.time_limit_s = float(time_limit_s)
        self.name = name
        #: where the last call's time went: the starters' construction and pricing, and PyVRP's part (s)
        self.last_split_s: dict[str, float] = {}

    def solve(self, instance, env, seed=None):
        start = time.perf_counter()
        deadline = start + self.time_limit_s
        instance = env.validate_instance(instance)
        seed = 0 if seed is None else int(seed)
        plans = [starter.solve(instance, env, seed=seed) for starter in self.starters]
        costs = [plan_cost_j(env, instance, routes) for routes in plans]
        best = int(np.argmin(costs))
        routes, cost = plans[best], costs[best]
        built = time.perf_counter()
        if deadline - built >= SEARCH_MIN_SHARE * self.time_limit_s:
            solver = PyVrpSolver(self.time_limit_s)
            data = solver.problem_data(instance, env)
            modelled = time.perf_counter()
            if deadline - modelled >= modelled - built:
                searched = solver.search(instance, env, Deadline(deadline), seed, routes, data=data)
                searched_cost = plan_cost_j(env, instance, searched)
                if searched_cost < cost:
                    routes = searched
        self.last_split_s = {"construction_s": built - start, "pyvrp_s": max(0.0, time.perf_counter() - built)}
        return routes


def plan_cost_j(env: UavDataCollectionEnv, instance: dict[str, np.ndarray], routes: list[list[int]]) -> float:
    """What the env charges for a plan: its energy plus the uncollected penalty, in joules."""
    info = env.replay_routes(routes, instance=instance)
    return float(info["energy_j"] + info["penalty_j"])


class RoutePolisher:
    """PyVRP's local search for one instance, run once to a local optimum from a given plan (no genetic search, no
    perturbation): relocate, swap and 2-opt style moves within and between routes, each accepted only when it lowers
    the cost and keeps the storage and battery limits. The PyVRP model, its neighbourhoods and the cost evaluator are
    built once per instance, so polishing several plans of one instance pays for them once; every call starts a search
    from the same seed, so a plan's polished result does not depend on what was polished before.

    The env prices the plan before and after and the cheaper one is returned, so polishing never makes a plan worse
    (PyVRP's integer rounding could otherwise disagree with the env by a joule).

    :param instance: a validated instance
    :param env: the env whose constants the routes respect
    :param seed: seed of the operators' random order
    """

    def __init__(self, instance: dict[str, np.ndarray], env: UavDataCollectionEnv, seed: int = 0) -> None:
        from pyvrp import PenaltyManager
        from pyvrp.PenaltyManager import PenaltyParams
        from pyvrp.search import compute_neighbours

        self.instance, self.env, self.seed = instance, env, int(seed)
        self._data = PyVrpSolver().problem_data(instance, env)
        self._neighbours = compute_neighbours(self._data, neighbourhood(instance))
        penalties = PenaltyParams()
        self._evaluator = PenaltyManager(penalties.midpoint_penalties(self._data), penalties).max_cost_evaluator()

    def __call__(self, routes: list[list[int]], cost_j: float | None = None) -> tuple[list[list[int]], float]:
        """The polished plan and its env cost (J).

        :param routes: the plan to improve, device indices per UAV
        :param cost_j: the plan's env cost where the caller already has it (else it is replayed)
        """
        import pyvrp
        from pyvrp.search import OPERATORS, LocalSearch, PerturbationManager, PerturbationParams

        routes = [list(map(int, route)) for route in routes]
        if cost_j is None:
            cost_j = plan_cost_j(self.env, self.instance, routes)
        search = LocalSearch(
            self._data,
            pyvrp.RandomNumberGenerator(seed=self.seed),
            self._neighbours,
            PerturbationManager(PerturbationParams(0, 0)),
        )
        for operator in OPERATORS:
            if operator.supports(self._data):
                search.add_operator(operator(self._data))
        improved = search(pyvrp.Solution(self._data, [r for r in routes if r]), self._evaluator, exhaustive=True)
        if not improved.is_feasible():
            return routes, cost_j
        polished = [[activity.idx for activity in route if activity.is_client()] for route in improved.routes()]
        polished_cost = plan_cost_j(self.env, self.instance, polished)
        return (polished, polished_cost) if polished_cost < cost_j else (routes, cost_j)


class LocalSearchPolish(RouteSolver):
    """A solver's plan, improved by :class:`RoutePolisher`.

    :param base: the solver whose plans are polished; the polished solver is called ``base.name + "+ls"``.
    """

    def __init__(self, base: RouteSolver) -> None:
        self.base = base
        self.name = f"{base.name}+ls"

    def solve(self, instance, env, seed=None):
        instance = env.validate_instance(instance)
        seed = 0 if seed is None else seed
        return RoutePolisher(instance, env, seed)(self.base.solve(instance, env, seed=seed))[0]


SOLVERS: dict[str, Callable[[], RouteSolver]] = {
    "pyvrp": PyVrpSolver,
    "greedy4": GreedySolver,
    "nearest": NearestSolver,
    "savings": SavingsSolver,
    "sweep": SweepSolver,
    "sweep-tours": lambda: SweepSolver(per_tour=True),
}


def warm_pyvrp(time_limit_s: float) -> WarmStartPyVrp:
    """``pyvrp-warm``: PyVRP started from the better of the savings and sweep-tours plans, ``time_limit_s`` seconds in
    all (the fair non-learned baseline at equal wall time)."""
    return WarmStartPyVrp([SavingsSolver(), SweepSolver(per_tour=True)], time_limit_s)


def make_solvers(time_limit_s: float) -> dict[str, RouteSolver]:
    """One instance of every solver in :data:`SOLVERS`, PyVRP with a search budget of ``time_limit_s`` seconds."""
    return {name: PyVrpSolver(time_limit_s) if name == "pyvrp" else factory() for name, factory in SOLVERS.items()}
