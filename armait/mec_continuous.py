"""The continuous Case 1 planner: a MAIT policy with the tanh-Gaussian head, trained by T-GRPO in the paper's action
space (a heading and a distance per UAV and slot, parametrised as a displacement, :mod:`armait_envs.mec_actions`).

:class:`MecContinuousPlanner` flies through :class:`armait_envs.mec_actions.DisplacementActions` on the env that scores
it, so its figures are the env's episode figures, as for every other baseline. Its search is one of :data:`SEARCHES`:
``"mean"`` flies the policy's mean action (``deterministic=True``); ``"priced"`` is learned proposals plus search: at
every slot, one UAV after the other, it prices the policy's mean move and ``n_samples - 1`` moves drawn from the
policy on the coming slot with the env's own costs and matching (eqs. (10)-(19),
:meth:`armait_envs.mec_batched.MecVecEnv.price`, the other UAVs at their choice so far), keeps the cheapest, then
replays the chosen moves on the scoring env. The search is :func:`armait_envs.mec_search.priced_search`, which the
non-learned ``grid-priced`` shares with a fixed grid of proposals in place of the policy's. ``"priced+grid"`` prices
both: the policy's proposals and that grid, starting from the policy's mean moves, so it can only find a cheaper
coming slot than either set alone.

MAIT's weights depend on neither N nor M: the UE tokens are a set, and the action head maps each UAV token to its own
move. The one M-sized table is the UAV index embedding, so a checkpoint trained with M
UAVs serves any N and any M up to its own (the first rows of the table); more UAVs are refused with a message.

Checkpoints share the Case 2 planner's weights-only format (:func:`armait.checkpoint_io.write_checkpoint`), with
``planner: "mec-continuous"``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

from armait.checkpoint_io import read_checkpoint, write_checkpoint
from armait.devices import torch_device
from armait_envs.baselines import Baseline
from armait_envs.mec import UavMecEnv
from armait_envs.mec_actions import DisplacementActions
from armait_envs.mec_search import grid_moves, grid_proposals, priced_search
from sb3_tgrpo.policies import MaitPolicy

PLANNER_KIND = "mec-continuous"
#: How the planner turns its policy into moves (see the module docstring).
SEARCHES = ("mean", "priced", "priced+grid")
#: The most joint moves ``"priced"`` compares per slot.
MAX_SAMPLES = 1024
#: The state-dict entries whose rows are the trained UAVs (sliced for a smaller fleet): the UAV index embedding, under
#: each name SB3 gives the shared features extractor.
UAV_INDEX_SUFFIX = "features_extractor.embedding.uav_index.weight"


def make_continuous_policy(env_kwargs: dict[str, Any], policy_kwargs: dict[str, Any]) -> Any:
    """An untrained critic-free ``MaitPolicy`` for the displacement-action MEC env of these arguments."""
    env = DisplacementActions(UavMecEnv(**env_kwargs))
    return MaitPolicy(env.observation_space, env.action_space, lambda _: 0.0, **policy_kwargs)


class MecContinuousPlanner(Baseline):
    """A trained continuous policy behind the :class:`~armait_envs.baselines.Baseline` interface (scored by the env).

    :param policy: the trained ``MaitPolicy`` of the displacement-action env of ``env_kwargs``
    :param env_kwargs: the training env's arguments
    :param metadata: what the checkpoint records about its training
    :param threads: torch threads while planning, restored after (``None``: leave torch's setting)
    :param search: one of :data:`SEARCHES`
    :param n_samples: ``"priced"``: the moves priced per UAV and slot, the policy's mean among them
    """

    name = "continuous"
    description = "the continuous planner (a heading and a distance per UAV and slot, the paper's action space)"

    def __init__(
        self,
        policy: Any,
        env_kwargs: dict[str, Any],
        metadata: dict[str, Any] | None = None,
        threads: int | None = 1,
        search: str = "priced",
        n_samples: int = 32,
    ) -> None:
        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
            raise ValueError(f"threads must be None or an integer >= 1, got {threads!r}")
        if search not in SEARCHES:
            raise ValueError(f"search must be one of {list(SEARCHES)}, got {search!r}")
        if isinstance(n_samples, bool) or not isinstance(n_samples, int) or not 2 <= n_samples <= MAX_SAMPLES:
            raise ValueError(f"n_samples must be an integer in [2, {MAX_SAMPLES}], got {n_samples!r}")
        self.search, self.n_samples = search, n_samples
        self.env_kwargs = dict(env_kwargs)
        self.metadata = dict(metadata or {})
        self.threads = threads
        self._policies: dict[tuple[int, int], Any] = {}
        self._state = {key: value.detach().clone() for key, value in policy.state_dict().items()}
        trained = UavMecEnv(**self.env_kwargs)
        self.trained_uavs, self.trained_slots = trained.n_uavs, trained.n_slots
        self._policies[(trained.max_ues, trained.n_uavs)] = policy

    @property
    def policy(self) -> Any:
        """The policy at its trained shape."""
        return next(iter(self._policies.values()))

    @property
    def decoding(self) -> str:
        """How the planner turns the policy into moves, in plain words (for reports)."""
        if self.search == "mean":
            return "the policy's mean moves"
        grid = f" and the {len(grid_moves())} grid moves" if self.search == "priced+grid" else ""
        return f"priced search (the mean, {self.n_samples - 1} sampled moves{grid} per UAV and slot, the cheapest kept)"

    def mismatches(self, config: dict[str, Any]) -> list[str]:
        """Why this planner cannot fly an env of ``config`` (``UavMecEnv.config``), as messages; empty when it can."""
        problems = []
        if config["n_uavs"] > self.trained_uavs:
            problems.append(
                f"n_uavs={config['n_uavs']} is more than the {self.trained_uavs} UAVs the checkpoint was trained with"
            )
        return problems

    def policy_for(self, env: UavMecEnv) -> Any:
        """The policy with the token slots of ``env`` (max_ues UEs, n_uavs UAVs), built once per shape."""
        shape = (env.max_ues, env.n_uavs)
        if shape not in self._policies:
            kwargs = {**self.env_kwargs, "n_ues": env.max_ues, "n_uavs": env.n_uavs, "n_slots": self.trained_slots}
            policy = make_continuous_policy(kwargs, dict(self.metadata.get("policy_kwargs", {})))
            state = {
                key: value[: env.n_uavs] if key.endswith(UAV_INDEX_SUFFIX) else value
                for key, value in self._state.items()
            }
            policy.load_state_dict(state)
            policy.set_training_mode(False)
            self._policies[shape] = policy.to(self.policy.device)
        return self._policies[shape]

    def to(self, device: str | th.device) -> MecContinuousPlanner:
        """Move the policy (and its copies for other fleet shapes) to ``device``; checkpoints stay device-independent.

        On CUDA the ``"priced"`` search draws its moves from CUDA's generator, so its plans differ from the CPU's
        (each is reproducible on its device); the mean moves agree to float precision.

        :param device: ``"cpu"``, ``"cuda"``, ``"cuda:N"``, ``"auto"`` (:func:`armait.devices.torch_device`)
        :return: this planner
        :raises ValueError: naming the value, for a device name torch does not know or a device this machine lacks
        """
        device = torch_device(device)
        for policy in self._policies.values():
            policy.to(device)
        return self

    def evaluate(self, env: gym.Env, instance: dict[str, np.ndarray], seed: int | None = None) -> dict[str, Any]:
        base = env.unwrapped
        if not isinstance(base, UavMecEnv):
            raise ValueError(f"MecContinuousPlanner plans for UavMecEnv, got {type(base).__name__}")
        mismatches = self.mismatches(base.config)
        if mismatches:
            raise ValueError("; ".join(mismatches))
        policy = self.policy_for(base)
        saved_threads = th.get_num_threads()
        if self.threads is not None:
            th.set_num_threads(self.threads)
        try:
            # Through ``env`` itself, not its base: a wrapper that records the flight sees every step.
            flight = DisplacementActions(env)
            obs, _ = flight.reset(seed=seed, options={"instance": instance})
            start = time.perf_counter()
            moves = self._priced_moves(policy, base, seed) if self.search != "mean" else None
            done, info = False, {}
            while not done:
                action = moves[base.slot] if moves is not None else policy.predict(obs, deterministic=True)[0]
                obs, _, terminated, truncated, info = flight.step(action)
                done = terminated or truncated
            return {**info, "solve_time_s": time.perf_counter() - start}
        finally:
            th.set_num_threads(saved_threads)

    def _priced_moves(self, policy: Any, base: UavMecEnv, seed: int | None) -> np.ndarray:
        """The displacement actions (T, M, 2) of the ``"priced"`` search on the episode ``base`` was just reset to:
        :func:`armait_envs.mec_search.priced_search` with the policy's mean move and ``n_samples - 1`` draws from it,
        and for ``"priced+grid"`` also ``grid-priced``'s grid (:func:`armait_envs.mec_search.grid_moves`)."""
        grid = grid_moves() if self.search == "priced+grid" else np.zeros((0, 2))

        def propose(obs: dict[str, np.ndarray], uav_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            # the search's rows share one state: the policy's draws come from the first n_samples of them
            drawn = {key: value[: self.n_samples] for key, value in obs.items()}
            distribution = policy.get_distribution(policy.obs_to_tensor(drawn)[0])
            shape = (self.n_samples, *uav_xy.shape)
            samples = np.clip(distribution.sample().cpu().numpy(), -1.0, 1.0).reshape(shape)
            mean = np.clip(distribution.mode().cpu().numpy(), -1.0, 1.0).reshape(shape)[0]
            return mean, np.concatenate([samples, grid_proposals(grid, uav_xy, base.d_max, base.area)])

        # The seed reaches the generator of the policy's device, whose state is restored afterwards, as the CPU's.
        forked = [policy.device] if policy.device.type == "cuda" else []
        with th.random.fork_rng(devices=forked), th.no_grad():
            th.manual_seed(0 if seed is None else seed)
            return priced_search(base, self.n_samples + len(grid), propose)

    # ------------------------------------------------------------------ checkpoints
    def save(self, path: str | Path) -> Path:
        """Write a weights-only checkpoint (atomically)."""
        return write_checkpoint(path, self.policy, self.env_kwargs, self.metadata, planner=PLANNER_KIND)

    @classmethod
    def load(cls, path: str | Path, search: str = "priced") -> MecContinuousPlanner:
        """Load a checkpoint written by :meth:`save` (weights only: no code runs), planning with ``search``.

        :raises ValueError: when the file is missing, not an armait checkpoint, or not a continuous planner
        """
        if search not in SEARCHES:  # before the file is read
            raise ValueError(f"search must be one of {list(SEARCHES)}, got {search!r}")
        return cls.from_payload(read_checkpoint(path), str(path), search)

    @classmethod
    def from_payload(
        cls, payload: dict[str, Any], source: str = "checkpoint", search: str = "priced"
    ) -> MecContinuousPlanner:
        """The planner of a checkpoint already read by :func:`armait.checkpoint_io.read_checkpoint`, with ``search``."""
        if payload.get("planner") != PLANNER_KIND:
            raise ValueError(f"{source!r} is not a continuous Case 1 ({PLANNER_KIND}) planner checkpoint")
        env_kwargs = dict(payload["env_kwargs"])
        policy = make_continuous_policy(env_kwargs, dict(payload["policy_kwargs"]))
        policy.load_state_dict(payload["state_dict"])
        policy.set_training_mode(False)
        metadata = {**payload["metadata"], "policy_kwargs": dict(payload["policy_kwargs"])}
        return cls(policy, env_kwargs, metadata, search=search)
