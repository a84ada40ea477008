"""The learned Case 2 planner: a trained MAIT construction policy, inference search, and weights-only checkpoints.

Search (Attention Model / POMO style). Every candidate is a complete plan built by the policy in the sequential env
and priced by the env (energy plus the uncollected penalty); the best candidate's routes are returned.

- ``greedy``: one rollout taking the most probable stop each step (eq. 15).
- ``sample``: the greedy rollout and ``n_samples`` sampled ones.
- ``augment``: the greedy rollout on each of the 8 symmetries of the square area (rotations and reflections keep
  every distance, so a plan's energy is the same on all of them; the policy sees 8 different inputs).
- ``augment-sample``: ``sample`` on each of the 8 symmetries.

``n_starts > 1`` adds POMO's multiple starts: each of those rollouts begins at a different device (the ones nearest to
the depot first), then follows the policy.

``polish = k > 0`` then improves the k cheapest distinct candidates with one descent of PyVRP's local search each
(:class:`armait_envs.solvers.RoutePolisher`) and returns the cheapest result: different starts fall into different local
optima, so polishing several beats polishing only the best.

Any fleet and any N: :func:`armait.decomposition.decompose` plans an instance as a whole when the policy serves it,
flying at most the training fleet, and otherwise as sweep sectors of one tour each, all decoded in one batch; a
search then runs per part, and the r-th candidate plan of the instance joins every part's r-th cheapest candidate.
Devices a first pass leaves uncollected (a battery too small for a sector's tour) are planned again with the UAVs it
left on the ground.

Checkpoints are weights-only ``.pt`` files (:mod:`armait.checkpoint_io`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.utils import obs_as_tensor

from armait.checkpoint_io import load_weights, read_checkpoint, write_checkpoint
from armait.decomposition import Decomposition, decompose
from armait.devices import torch_device
from armait_envs.baselines import RouteSolver, check_route_env
from armait_envs.batched import DataCollectionVecEnv
from armait_envs.data_collection import UavDataCollectionEnv, dihedral_instance
from armait_envs.solvers import RoutePolisher, plan_cost_j
from sb3_tgrpo.policies import MaitPolicy

SEARCHES = ("greedy", "sample", "augment", "augment-sample")
#: The largest alpha of the pointer's distance prior accepted. The pointer's logits are clipped to |u| <= 10 and
#: distances to >= 1e-6, so at 1,000 the prior already decides every step (greedy decoding is nearest-neighbour);
#: far larger ones overflow the float32 logits into inf and nan (1e308 did).
MAX_DISTANCE_BIAS = 1000.0


def check_distance_bias(alpha: Any, name: str = "distance_bias") -> float:
    """``alpha`` as a float, when it is a number in [0, :data:`MAX_DISTANCE_BIAS`].

    :param alpha: the prior's exponent
    :param name: the argument's name in the error (``--distance-bias`` for a command line)
    :raises ValueError: naming ``name`` and the value otherwise
    """
    if isinstance(alpha, bool) or not isinstance(alpha, int | float) or not (math.isfinite(alpha) and alpha >= 0):
        raise ValueError(f"{name} must be a finite number >= 0, got {alpha!r}")
    if alpha > MAX_DISTANCE_BIAS:
        raise ValueError(
            f"{name} must be at most {MAX_DISTANCE_BIAS:g} (there the prior already decides every step), got {alpha!r}"
        )
    return float(alpha)


@dataclass(frozen=True)
class Candidate:
    """One rollout to build: a symmetry of the instance, greedy or sampled, an optional forced first device, and the
    part (sub-instance) of a decomposed instance it plans."""

    symmetry: int = 0
    deterministic: bool = True
    first_device: int | None = None
    part: int = 0


def candidates(search: str, n_samples: int, n_starts: int, start_devices: np.ndarray, part: int = 0) -> list[Candidate]:
    """The rollouts a search builds for one part (see the module docstring)."""
    if search not in SEARCHES:
        raise ValueError(f"search must be one of {SEARCHES}, got {search!r}")
    if n_samples < 1 or n_starts < 1:
        raise ValueError(f"n_samples and n_starts must be >= 1, got n_samples={n_samples}, n_starts={n_starts}")
    symmetries = range(8) if search.startswith("augment") else range(1)
    starts: list[int | None] = [None] if n_starts == 1 else [int(d) for d in start_devices[:n_starts]]
    out = []
    for k in symmetries:
        for first in starts:
            out.append(Candidate(k, True, first, part))
            if search.endswith("sample"):
                out.extend(Candidate(k, False, first, part) for _ in range(n_samples))
    return out


def build_plans(
    policy: Any,
    env_kwargs: dict[str, Any],
    instances: list[dict[str, np.ndarray]],
    plan: list[Candidate],
    seed: int = 0,
) -> list[tuple[float, list[list[int]]]]:
    """Roll out every candidate in lock step (one batched policy call per step) and price it.

    :param policy: a MAIT policy for the sequential env (``get_distribution`` on observation batches)
    :param env_kwargs: the env's constructor arguments (sequential construction)
    :param instances: the instances (parts) in metres and MB; candidate ``c`` plans ``instances[c.part]``
    :param plan: the rollouts to build
    :param seed: seed of the sampled rollouts
    :return: per candidate, its cost in joules (energy + uncollected penalty) and its routes
    """
    envs = DataCollectionVecEnv(len(plan), **env_kwargs)
    area = envs.template.area_m
    envs.set_options([{"instance": dihedral_instance(instances[c.part], area, c.symmetry)} for c in plan])
    observations = envs.reset()
    deterministic = th.tensor([c.deterministic for c in plan])
    first = np.array([-1 if c.first_device is None else c.first_device for c in plan])
    done = np.zeros(len(plan), dtype=bool)
    infos: list[dict[str, Any]] = [{} for _ in plan]
    # The logits come back to the CPU and are sampled there with a CPU generator: a seed draws the same rollouts
    # whichever device the policy runs on.
    generator = th.Generator().manual_seed(int(seed))
    # Any joint action: the first UAV's logits condition on no earlier UAV's choice.
    placeholder_actions = th.zeros(len(plan), 1, dtype=th.long, device=policy.device)
    policy.set_training_mode(False)
    first_step = True
    while not done.all():
        with th.no_grad():
            distribution = policy.get_distribution(obs_as_tensor(observations, policy.device))
            logits = distribution.conditional_logits(placeholder_actions)[:, 0].cpu()
        greedy = logits.argmax(dim=-1)
        sampled = th.multinomial(th.softmax(logits, dim=-1), 1, generator=generator).squeeze(-1)
        actions = th.where(deterministic, greedy, sampled).numpy()
        if first_step:
            actions = np.where(first >= 0, first + 1, actions)
            first_step = False
        observations, _, terminated, step_infos = envs.step(actions)
        for i in np.flatnonzero(terminated & ~done):
            infos[i] = step_infos[i]  # rows already done have auto-reset: their later steps are ignored
        done |= terminated
    return [(float(info["energy_j"] + info["penalty_j"]), info["routes"]) for info in infos]


class LearnedPlanner(RouteSolver):
    """A trained MAIT construction policy behind the :class:`~armait_envs.baselines.RouteSolver` interface.

    :param policy: the trained policy (sequential-construction ``MaitPolicy``)
    :param env_kwargs: the training env's arguments; its physical constants must match the env it plans for
    :param search: ``greedy``, ``sample``, ``augment`` or ``augment-sample``
    :param n_samples: sampled rollouts per symmetry and start (``sample`` searches)
    :param n_starts: forced distinct first devices (POMO), nearest to the depot first; 1 = none. Whole instances
        only: a sector of a decomposed instance is one tour, whose first device the policy picks
    :param metadata: what the checkpoint records about its training
    :param polish: how many of the cheapest distinct candidates local search improves (0: none)
    :param threads: torch threads while planning, restored after (``None``: leave torch's setting). The rollouts are
        small batched steps whose time is mostly per-call overhead, so one thread is fastest: 0.3-0.5 s per N = 50
        augment search with 1 thread, against 1.0-1.8 s with 2 on a loaded 2-core machine
    :param direct_devices: the most devices planned as one instance (default: the policy's token slots); larger
        instances are decomposed into sectors (:mod:`armait.decomposition`)
    """

    name = "learned"

    def __init__(
        self,
        policy: Any,
        env_kwargs: dict[str, Any],
        search: str = "greedy",
        n_samples: int = 16,
        n_starts: int = 1,
        metadata: dict[str, Any] | None = None,
        polish: int = 0,
        threads: int | None = 1,
        direct_devices: int | None = None,
    ) -> None:
        candidates(search, n_samples, n_starts, np.zeros(0))  # validates the arguments
        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
            raise ValueError(f"threads must be None or an integer >= 1, got {threads!r}")
        self.threads = threads
        if isinstance(polish, bool) or not isinstance(polish, int) or polish < 0:
            raise ValueError(f"polish must be an integer >= 0, got {polish!r}")
        self.policy = policy
        self.env_kwargs = dict(env_kwargs)
        self.max_devices = int(policy.observation_space["nodes"].shape[0])
        if direct_devices is not None and (isinstance(direct_devices, bool) or direct_devices < 1):
            raise ValueError(f"direct_devices must be None or an integer >= 1, got {direct_devices!r}")
        self.direct_devices = self.max_devices if direct_devices is None else min(int(direct_devices), self.max_devices)
        #: the UAVs of the training instances: the most a whole instance flies (more stay on the depot)
        self.trained_fleet = int(self.env_kwargs.get("n_uavs", 4))
        self.search = search
        self.n_samples = n_samples
        self.n_starts = n_starts
        self.metadata = dict(metadata or {})
        self.polish = polish
        self.last_search_time_s: float | None = None
        self._policies: dict[int, Any] = {self.max_devices: policy}
        #: the planner whose policy builds the tours of a decomposed instance's sweep sectors (``None``: this one's),
        #: one trained on sector instances (``layout="sectors"``, recipe ``dcsec-l6``)
        self.sector_planner: LearnedPlanner | None = None

    def policy_for(self, slots: int) -> Any:
        """The policy with room for ``slots`` devices: the trained one when it has at most twice that many token
        slots (padding costs time on every decoding step), else a copy with the same weights and ``slots`` rounded up
        to a multiple of 32 (MAIT's weights do not depend on the number of tokens)."""
        if slots <= self.max_devices < 2 * slots:
            return self.policy
        size = -(-int(slots) // 32) * 32
        if size not in self._policies:
            kwargs = dict(self.env_kwargs, n_devices=size, max_devices=size)
            env = UavDataCollectionEnv(construction="sequential", **kwargs)
            parameters = self.policy._get_constructor_parameters()
            parameters.update(observation_space=env.observation_space, action_space=env.action_space)
            parameters["max_steps"] = int(self.policy.features_extractor.embedding.temporal.weight.shape[0])
            copy = type(self.policy)(**parameters)
            copy.load_state_dict(self.policy.state_dict())
            self._policies[size] = copy.to(self.policy.device)
        return self._policies[size]

    def to(self, device: str | th.device) -> LearnedPlanner:
        """Move the policy (and its copies for other sizes) to ``device``; checkpoints stay device-independent.

        :param device: ``"cpu"``, ``"cuda"``, ``"cuda:N"``, ``"auto"`` (:func:`armait.devices.torch_device`)
        :return: this planner
        :raises ValueError: naming the value, for a device name torch does not know or a device this machine lacks
        """
        device = torch_device(device)
        for policy in self._policies.values():
            policy.to(device)
        if self.sector_planner is not None:
            self.sector_planner.to(device)
        return self

    def decomposition(
        self, instance: dict[str, np.ndarray], env: UavDataCollectionEnv, fleet: int | None = None
    ) -> Decomposition:
        """The parts this planner plans ``instance`` in (:func:`armait.decomposition.decompose`).

        :param fleet: the UAVs it may fly (default: the env's ``n_uavs``)
        :raises ValueError: when the fleet is too small for sectors the planner serves (the message names the limit)
        """
        fleet = env.n_uavs if fleet is None else fleet
        return decompose(instance, env, fleet, self.direct_devices, self.trained_fleet)

    def _ranked_plans(
        self, instance: dict[str, np.ndarray], env: UavDataCollectionEnv, fleet: int, seed: int, count: int
    ) -> list[tuple[float, list[list[int]]]]:
        """Up to ``count`` distinct plans of ``instance`` flying at most ``fleet`` UAVs, cheapest first, with their
        costs in joules (energy + uncollected penalty): the r-th joins every part's r-th cheapest distinct candidate.
        """
        decomposition = self.decomposition(instance, env, fleet)
        parts = [decomposition.sub_instance(instance, k) for k in range(len(decomposition.parts))]
        plan: list[Candidate] = []
        for k, part in enumerate(parts):
            order = np.argsort(np.linalg.norm(part["devices_xy"] - part["depot_xy"], axis=1), kind="stable")
            starts = min(self.n_starts, len(order)) if len(parts) == 1 else 1
            plan.extend(candidates(self.search, self.n_samples, starts, order, part=k))
        sectors = len(parts) > 1 and self.sector_planner is not None
        policy = (self.sector_planner if sectors else self).policy_for(decomposition.largest)
        slots = int(policy.observation_space["nodes"].shape[0])
        kwargs = dict(env.config, n_devices=slots, max_devices=slots, n_uavs=decomposition.fleet)
        built = build_plans(policy, kwargs, parts, plan, seed=seed)
        per_part: list[list[tuple[float, list[list[int]]]]] = [[] for _ in parts]
        for candidate, (cost, routes) in sorted(zip(plan, built, strict=True), key=lambda item: item[1][0]):
            kept = per_part[candidate.part]
            if all(routes != other for _, other in kept):
                kept.append((cost, routes))
        ranked = []
        for r in range(min(count, max(len(kept) for kept in per_part))):
            picks = [kept[min(r, len(kept) - 1)] for kept in per_part]
            ranked.append((sum(cost for cost, _ in picks), decomposition.merge([routes for _, routes in picks])))
        return ranked

    def _complete(
        self,
        instance: dict[str, np.ndarray],
        env: UavDataCollectionEnv,
        cost: float,
        routes: list[list[int]],
        seed: int,
    ) -> tuple[float, list[list[int]]]:
        """Plan the devices a plan leaves uncollected with the UAVs it leaves on the depot, while that collects more."""
        repaired = False
        while len(routes) < env.n_uavs:
            served = np.zeros(len(instance["data_mb"]), dtype=bool)
            served[[device for route in routes for device in route]] = True
            left = np.flatnonzero(~served)
            if not left.size:
                break
            rest = Decomposition((left,), fleet=env.n_uavs - len(routes))
            _, extra = self._ranked_plans(rest.sub_instance(instance, 0), env, rest.fleet, seed, 1)[0]
            if not any(extra):
                break
            routes = routes + rest.merge([extra])
            repaired = True
        return (plan_cost_j(env, instance, routes) if repaired else cost), routes

    def solve(self, instance, env, seed=None):
        check_route_env(f"{type(self).__name__} ({self.name})", env)
        env = env.unwrapped
        instance = env.validate_instance(instance)
        start = time.perf_counter()
        seed = 0 if seed is None else int(seed)
        saved_threads = th.get_num_threads()
        if self.threads is not None:
            th.set_num_threads(self.threads)
        try:
            ranked = self._ranked_plans(instance, env, env.n_uavs, seed, max(1, self.polish))
            results = [self._complete(instance, env, cost, routes, seed) for cost, routes in ranked]
        finally:
            if self.threads is not None:
                th.set_num_threads(saved_threads)
        best_cost, best = min(results, key=lambda result: result[0])
        if self.polish:
            polisher = RoutePolisher(instance, env, seed)
            for cost, routes in results:
                polished, polished_cost = polisher(routes, cost)
                if polished_cost < best_cost:
                    best_cost, best = polished_cost, polished
        self.last_search_time_s = time.perf_counter() - start
        return best

    # ------------------------------------------------------------------ checkpoints
    def save(self, path: str | Path) -> Path:
        """Write a weights-only checkpoint (atomically: a temporary file renamed into place)."""
        return write_checkpoint(path, self.policy, self.env_kwargs, self.metadata)

    @classmethod
    def load(cls, path: str | Path, search: str = "greedy", **options: Any) -> LearnedPlanner:
        """Load a checkpoint written by :meth:`save` (weights only: no code runs).

        :param search: the search (see :meth:`from_payload`)
        :param options: the other options of :meth:`from_payload`
        :raises ValueError: when the file is missing or not an armait planner checkpoint
        """
        return cls.from_payload(read_checkpoint(path), search, **options, source=str(path))

    @classmethod
    def from_payload(
        cls,
        payload: dict[str, Any],
        search: str = "greedy",
        n_samples: int = 16,
        n_starts: int = 1,
        max_devices: int | None = None,
        polish: int = 0,
        distance_bias: float | None = None,
        direct_devices: int | None = None,
        source: str = "checkpoint",
    ) -> LearnedPlanner:
        """The planner of a checkpoint already read by :func:`armait.checkpoint_io.read_checkpoint`.

        :param search: ``greedy``, ``sample``, ``augment`` or ``augment-sample``
        :param n_samples: sampled rollouts per symmetry and start
        :param n_starts: forced distinct first devices (POMO)
        :param max_devices: token slots of the rebuilt policy (default: the training env's). MAIT's weights do not
            depend on the number of tokens, so a checkpoint trained at N = 100 can plan N = 500 (its temporal table
            keeps the trained length; later steps share its last row).
        :param polish: candidates improved by local search (see the class)
        :param distance_bias: alpha of the pointer's distance prior in place of the checkpoint's own (which is 0
            unless it was trained or tuned with one); it has no weights, so any alpha >= 0 loads
        :param direct_devices: the most devices planned as one instance (default: the rebuilt policy's token slots)
        :param source: how errors name the checkpoint (its path)
        :raises ValueError: when the payload is not a Case 2 planner checkpoint, or its weights do not fit the policy
            its arguments build
        """
        trained_max_devices(payload, source)  # a Case 2 checkpoint, before anything is built
        env_kwargs, policy_kwargs = dict(payload["env_kwargs"]), dict(payload["policy_kwargs"])
        if distance_bias is not None:
            policy_kwargs["distance_bias"] = check_distance_bias(distance_bias)
        if max_devices is not None:
            temporal = payload["state_dict"].get("features_extractor.embedding.temporal.weight")
            if temporal is None:
                raise ValueError(f"{source!r} lacks the MAIT temporal table a larger policy is rebuilt with")
            policy_kwargs["max_steps"] = int(temporal.shape[0])
            env_kwargs["max_devices"] = int(max_devices)
            env_kwargs["n_devices"] = min(int(env_kwargs["n_devices"]), int(max_devices))
        try:
            policy = make_policy(env_kwargs, policy_kwargs)
        except TypeError as error:  # an argument the policy does not take
            raise ValueError(f"{source!r} records policy arguments MAIT does not take: {error}") from error
        load_weights(policy, payload["state_dict"], source)
        return cls(
            policy, env_kwargs, search, n_samples, n_starts, payload["metadata"], polish, direct_devices=direct_devices
        )


def trained_max_devices(payload: dict[str, Any], source: str = "checkpoint") -> int:
    """The token slots a Case 2 checkpoint's policy was trained with.

    :param source: how errors name the checkpoint (its path)
    :raises ValueError: when the payload is another kind of planner's (a Case 1 one) or records no device count
    """
    if payload.get("planner") is not None:
        raise ValueError(f"{source!r} is a {payload['planner']!r} (Case 1) checkpoint, not a Case 2 planner's")
    env_kwargs = payload["env_kwargs"]
    try:
        return int(env_kwargs.get("max_devices") or env_kwargs["n_devices"])
    except (KeyError, TypeError, ValueError) as error:
        raise ValueError(f"{source!r} records no device count (n_devices) of a Case 2 planner") from error


def make_policy(env_kwargs: dict[str, Any], policy_kwargs: dict[str, Any]) -> Any:
    """A critic-free MAIT policy for the sequential env with these arguments (untrained)."""
    env = UavDataCollectionEnv(construction="sequential", **env_kwargs)
    return MaitPolicy(env.observation_space, env.action_space, lambda _: 0.0, **policy_kwargs)
