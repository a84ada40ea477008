"""The continuous Case 1 planner: a MAIT policy with the tanh-Gaussian head, trained by T-GRPO in the paper's action
space (a heading and a distance per UAV and slot, parametrised as a displacement, :mod:`envs.mec_actions`).

:class:`MecContinuousPlanner` flies the policy's mean action (``deterministic=True``) through
:class:`envs.mec_actions.DisplacementActions` on the env that scores it, so its figures are the env's episode figures,
as for every other baseline. MAIT's weights depend on neither N nor M: the UE tokens are a set, and the action head
maps each UAV token to its own move. The one M-sized table is the UAV index embedding, so a checkpoint trained with M
UAVs serves any N and any M up to its own (the first rows of the table); more UAVs are refused with a message.

Checkpoints share the Case 2 planner's weights-only format (:func:`armait.planner.write_checkpoint`), with
``planner: "mec-continuous"``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

from armait.planner import read_checkpoint, write_checkpoint
from envs.baselines import Baseline
from envs.mec import UavMecEnv
from envs.mec_actions import DisplacementActions

PLANNER_KIND = "mec-continuous"
#: The state-dict entries whose rows are the trained UAVs (sliced for a smaller fleet): the UAV index embedding, under
#: each name SB3 gives the shared features extractor.
UAV_INDEX_SUFFIX = "features_extractor.embedding.uav_index.weight"


def make_continuous_policy(env_kwargs: dict[str, Any], policy_kwargs: dict[str, Any]) -> Any:
    """An untrained critic-free ``MaitPolicy`` for the displacement-action MEC env of these arguments."""
    from sb3_tgrpo.policies import MaitPolicy

    env = DisplacementActions(UavMecEnv(**env_kwargs))
    return MaitPolicy(env.observation_space, env.action_space, lambda _: 0.0, **policy_kwargs)


class MecContinuousPlanner(Baseline):
    """A trained continuous policy behind the :class:`~envs.baselines.Baseline` interface (scored by the env).

    :param policy: the trained ``MaitPolicy`` of the displacement-action env of ``env_kwargs``
    :param env_kwargs: the training env's arguments
    :param metadata: what the checkpoint records about its training
    :param threads: torch threads while planning, restored after (``None``: leave torch's setting)
    """

    name = "continuous"
    description = "the continuous planner (a heading and a distance per UAV and slot, the paper's action space)"

    def __init__(
        self, policy: Any, env_kwargs: dict[str, Any], metadata: dict[str, Any] | None = None, threads: int | None = 1
    ) -> None:
        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
            raise ValueError(f"threads must be None or an integer >= 1, got {threads!r}")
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
            self._policies[shape] = policy
        return self._policies[shape]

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
            done, info = False, {}
            while not done:
                action, _ = policy.predict(obs, deterministic=True)
                obs, _, terminated, truncated, info = flight.step(action)
                done = terminated or truncated
            return {**info, "solve_time_s": time.perf_counter() - start}
        finally:
            th.set_num_threads(saved_threads)

    # ------------------------------------------------------------------ checkpoints
    def save(self, path: str | Path) -> Path:
        """Write a weights-only checkpoint (atomically)."""
        return write_checkpoint(path, self.policy, self.env_kwargs, self.metadata, planner=PLANNER_KIND)

    @classmethod
    def load(cls, path: str | Path) -> MecContinuousPlanner:
        """Load a checkpoint written by :meth:`save` (weights only: no code runs).

        :raises ValueError: when the file is missing, not an armait checkpoint, or not a continuous planner
        """
        return cls.from_payload(read_checkpoint(path), str(path))

    @classmethod
    def from_payload(cls, payload: dict[str, Any], source: str = "checkpoint") -> MecContinuousPlanner:
        """The planner of a checkpoint already read by :func:`armait.planner.read_checkpoint`."""
        if payload.get("planner") != PLANNER_KIND:
            raise ValueError(f"{source!r} is not a continuous Case 1 ({PLANNER_KIND}) planner checkpoint")
        env_kwargs = dict(payload["env_kwargs"])
        policy = make_continuous_policy(env_kwargs, dict(payload["policy_kwargs"]))
        policy.load_state_dict(payload["state_dict"])
        policy.set_training_mode(False)
        return cls(policy, env_kwargs, {**payload["metadata"], "policy_kwargs": dict(payload["policy_kwargs"])})
