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
(:class:`envs.solvers.RoutePolisher`) and returns the cheapest result: different starts fall into different local
optima, so polishing several beats polishing only the best.

Any fleet and any N: :func:`armait.decomposition.decompose` plans an instance as a whole when the policy serves it,
flying at most the training fleet, and otherwise as sweep sectors of one tour each, all decoded in one batch; a
search then runs per part, and the r-th candidate plan of the instance joins every part's r-th cheapest candidate.
Devices a first pass leaves uncollected (a battery too small for a sector's tour) are planned again with the UAVs it
left on the ground.

Checkpoints are one ``.pt`` file of tensors and plain values, loaded with ``torch.load(weights_only=True)``, so a
checkpoint cannot run code (SB3's ``.zip`` models unpickle Python objects: load only trusted ones). Each records the
SHA-256 of its weights (:func:`weights_sha256`), checked on every read; a shipped file is checked against the
package's ``SHA256SUMS`` first (:func:`armait.checkpoints.verify_shipped`).
"""

from __future__ import annotations

import hashlib
import io
import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.utils import obs_as_tensor

from armait.decomposition import Decomposition, decompose
from armait.outputs import atomic_write_bytes
from envs.baselines import RouteSolver, check_route_env
from envs.data_collection import UavDataCollectionEnv, dihedral_instance
from envs.solvers import RoutePolisher, plan_cost_j

SEARCHES = ("greedy", "sample", "augment", "augment-sample")
CHECKPOINT_FORMAT = "armait-planner-1"
#: The mappings every checkpoint holds (a kind of planner may add its own fields).
CHECKPOINT_FIELDS = ("env_kwargs", "policy_kwargs", "metadata", "state_dict")


class UncheckedCheckpointWarning(UserWarning):
    """A checkpoint written before checkpoints recorded the SHA-256 of their weights, which is not a shipped file or
    an exact copy of one: an alteration of its weights cannot be detected."""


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
    from envs.batched import DataCollectionVecEnv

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
    """A trained MAIT construction policy behind the :class:`~envs.baselines.RouteSolver` interface.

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
        from armait.devices import torch_device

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
        """The planner of a checkpoint already read by :func:`read_checkpoint`.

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
        from armait.prior import check_distance_bias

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


def write_checkpoint(
    path: str | Path, policy: Any, env_kwargs: dict[str, Any], metadata: dict[str, Any], **fields: Any
) -> Path:
    """Write a policy's weights and plain values as a checkpoint (atomically: a temporary file renamed into place).

    :param path: the ``.pt`` file
    :param policy: the policy whose ``state_dict`` is saved
    :param env_kwargs: the training env's arguments
    :param metadata: what the checkpoint records about its training (``policy_kwargs`` rebuilds the policy)
    :param fields: further plain values of the payload (a kind of planner's own settings)
    """
    path = Path(path)
    state_dict = {key: value.detach().cpu() for key, value in policy.state_dict().items()}
    payload = {
        "format": CHECKPOINT_FORMAT,
        "env_kwargs": env_kwargs,
        "policy_kwargs": metadata.get("policy_kwargs", {}),
        "metadata": metadata,
        "state_dict": state_dict,
        "weights_sha256": weights_sha256(state_dict),
        **fields,
    }
    buffer = io.BytesIO()
    th.save(payload, buffer)
    atomic_write_bytes(path, buffer.getvalue())
    return path


def weights_sha256(state_dict: dict[str, th.Tensor]) -> str:
    """SHA-256 (hex) of a state dict: every tensor's name, dtype, shape and bytes, in name order.

    :param state_dict: the weights
    """
    digest = hashlib.sha256()
    for key in sorted(state_dict):
        tensor = state_dict[key].detach().cpu().contiguous()
        digest.update(f"{key}|{tensor.dtype}|{tuple(tensor.shape)}|".encode())
        digest.update(tensor.reshape(-1).view(th.uint8).numpy().tobytes())
    return digest.hexdigest()


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """The contents of a planner checkpoint, read weights only (no code runs), with its weights checked.

    A file of the shipped folder must match the package's ``SHA256SUMS``; a checkpoint that records the SHA-256 of
    its weights must match it. One that records none (written before checkpoints did) and is no exact copy of a
    shipped file loads with an :class:`UncheckedCheckpointWarning`.

    :raises ValueError: when the file is missing, altered, or not a complete armait planner checkpoint
    """
    return read_checkpoint_file(path)[0]


def read_checkpoint_file(path: str | Path) -> tuple[dict[str, Any], str]:
    """:func:`read_checkpoint`, with the SHA-256 (hex) of the very bytes it read: what a result records of the
    checkpoint that flew (hashing the file again could hash another file that replaced it meanwhile).

    :raises ValueError: as :func:`read_checkpoint`
    """
    from armait.checkpoints import verify_shipped  # the package imports this module

    path = checkpoint_path(path)
    data = path.read_bytes()
    if not data:
        raise ValueError(f"checkpoint {str(path)!r} is an empty file, not a planner checkpoint")
    digest = hashlib.sha256(data).hexdigest()
    shipped = verify_shipped(path, digest)
    try:
        with warnings.catch_warnings():  # torch warns of a pickle protocol in text that suggests weights_only=False
            warnings.simplefilter("ignore")
            payload = th.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as error:
        # A corrupt or foreign file. torch's own text suggests weights_only=False, which would run the file's code.
        message = f"checkpoint {str(path)!r} is not a planner checkpoint (not a weights-only armait file)"
        raise ValueError(message) from error
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"checkpoint {str(path)!r} is not a planner checkpoint (no {CHECKPOINT_FORMAT!r} format)")
    absent = [key for key in CHECKPOINT_FIELDS if not isinstance(payload.get(key), dict)]
    if absent:
        raise ValueError(f"checkpoint {str(path)!r} is incomplete: it has no {', '.join(absent)}")
    if not all(isinstance(value, th.Tensor) for value in payload["state_dict"].values()):
        raise ValueError(f"checkpoint {str(path)!r} is incomplete: its state_dict holds values that are not tensors")
    recorded = payload.get("weights_sha256")
    if recorded is not None and recorded != weights_sha256(payload["state_dict"]):
        raise ValueError(f"checkpoint {str(path)!r} is altered: its weights differ from their recorded SHA-256")
    if recorded is None and not shipped:
        warnings.warn(
            f"checkpoint {str(path)!r} records no SHA-256 of its weights (written before armait recorded one) and "
            "is no copy of a shipped file, so an alteration cannot be detected; resave a file you trust with "
            "`armait set-prior` to record one",
            UncheckedCheckpointWarning,
            stacklevel=3,
        )
    return payload, digest


def checkpoint_path(path: Any, name: str = "checkpoint") -> Path:
    """``path`` as the path of an existing checkpoint file.

    ``Path("")`` is the current folder, and a folder is no file either, so both used to read as a checkpoint that
    "does not exist".

    :param path: a ``str`` or ``os.PathLike``
    :param name: how the error names the argument (``checkpoint``, ``sectors``)
    :raises ValueError: naming ``name`` and the value, for another type, an empty name, a folder or a missing file
    """
    if not isinstance(path, (str, os.PathLike)):
        raise ValueError(f"{name} must be a path (str or os.PathLike), got {path!r} ({type(path).__name__})")
    if not str(os.fspath(path)).strip():
        raise ValueError(f"{name} is empty ({path!r}): name a planner checkpoint (.pt) file")
    path = Path(path)
    if path.is_dir():
        inside = sorted(child.name for child in path.glob("*.pt"))[:3]
        hint = f" (it holds {', '.join(inside)})" if inside else ""
        raise ValueError(f"{name} {str(path)!r} is a folder, not a checkpoint file: name the .pt file in it{hint}")
    if not path.is_file():
        what = "is not a regular file" if path.exists() else "does not exist"
        raise ValueError(f"{name} {str(path)!r} {what}")
    return path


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


def load_weights(policy: th.nn.Module, state_dict: dict[str, th.Tensor], source: str = "checkpoint") -> None:
    """Load a checkpoint's weights into the policy its arguments built.

    :param source: how errors name the checkpoint (its path)
    :raises ValueError: naming the first missing, unexpected or misshapen weights (torch's error spans many lines)
    """
    try:
        result = policy.load_state_dict(state_dict, strict=False)
    except RuntimeError as error:  # a weight of another shape
        detail = " ".join(str(error).split("\n\t")[1:2]) or str(error).splitlines()[0]
        raise ValueError(f"{source!r} does not fit its policy: {detail.strip()}") from error
    for kind, keys in (("lacks", result.missing_keys), ("has unexpected", result.unexpected_keys)):
        if keys:
            raise ValueError(f"{source!r} {kind} weights {keys[:3]}{' ...' if len(keys) > 3 else ''}")


def make_policy(env_kwargs: dict[str, Any], policy_kwargs: dict[str, Any]) -> Any:
    """A critic-free MAIT policy for the sequential env with these arguments (untrained)."""
    from sb3_tgrpo.policies import MaitPolicy

    env = UavDataCollectionEnv(construction="sequential", **env_kwargs)
    return MaitPolicy(env.observation_space, env.action_space, lambda _: 0.0, **policy_kwargs)
