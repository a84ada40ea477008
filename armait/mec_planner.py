"""The learned Case 1 planner: a trained MAIT policy that picks each UAV's move among candidate end points.

The policy acts in :class:`armait_envs.mec_moves.MecMoveChoice` (one pointer choice per UAV and slot over hovering and
``n_headings`` x ``distance_fractions`` end points, each token carrying what the env's own model says the move saves).
:class:`MecLearnedPlanner` flies it greedily (the most probable candidate at every decision) on the MEC env that
scores it, so its results are the env's episode figures, as for every other baseline.

Checkpoints share the Case 2 planner's weights-only format (:func:`armait.checkpoint_io.write_checkpoint`), with
``planner: "mec-moves"`` and the ``move_kwargs`` of the candidate set.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

from armait.checkpoint_io import load_weights, read_checkpoint, write_checkpoint
from armait.devices import torch_device
from armait_envs.baselines import Baseline
from armait_envs.mec import UavMecEnv
from armait_envs.mec_moves import MecMoveChoice, fly_choices
from sb3_tgrpo.policies import MaitPolicy

PLANNER_KIND = "mec-moves"
#: Settings of the env that change what the policy sees and must match the checkpoint's.
MATCHED_SETTINGS = ("n_uavs", "n_slots")


def make_mec_policy(env_kwargs: dict[str, Any], move_kwargs: dict[str, Any], policy_kwargs: dict[str, Any]) -> Any:
    """An untrained critic-free ``MaitPolicy`` for the move-choice env of these arguments."""
    env = MecMoveChoice(UavMecEnv(**env_kwargs), **move_kwargs)
    return MaitPolicy(env.observation_space, env.action_space, lambda _: 0.0, **policy_kwargs)


class MecLearnedPlanner(Baseline):
    """A trained move-choice policy behind the :class:`~armait_envs.baselines.Baseline` interface (scored by the env).

    :param policy: the trained ``MaitPolicy`` of a :class:`~armait_envs.mec_moves.MecMoveChoice` env
    :param env_kwargs: the training env's arguments
    :param move_kwargs: the candidate set (``MecMoveChoice`` arguments)
    :param metadata: what the checkpoint records about its training
    :param threads: torch threads while planning, restored after (``None``: leave torch's setting); one decision is
        a small forward pass, so one thread is fastest
    """

    name = "learned"
    description = "the move-choice planner (one of hovering and 32 candidate end points per UAV and slot)"
    decoding = "greedy decoding"

    def __init__(
        self,
        policy: Any,
        env_kwargs: dict[str, Any],
        move_kwargs: dict[str, Any],
        metadata: dict[str, Any] | None = None,
        threads: int | None = 1,
    ) -> None:
        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
            raise ValueError(f"threads must be None or an integer >= 1, got {threads!r}")
        self.policy = policy
        self.env_kwargs = dict(env_kwargs)
        self.move_kwargs = dict(move_kwargs)
        self.metadata = dict(metadata or {})
        self.threads = threads
        trained = UavMecEnv(**self.env_kwargs).config
        self.trained_settings = {name: trained[name] for name in MATCHED_SETTINGS}

    def to(self, device: str | th.device) -> MecLearnedPlanner:
        """Move the policy to ``device`` (its ``predict`` takes the observations there); checkpoints stay
        device-independent.

        :param device: ``"cpu"``, ``"cuda"``, ``"cuda:N"``, ``"auto"`` (:func:`armait.devices.torch_device`)
        :return: this planner
        :raises ValueError: naming the value, for a device name torch does not know or a device this machine lacks
        """
        device = torch_device(device)
        self.policy.to(device)
        return self

    def mismatches(self, config: dict[str, Any]) -> list[str]:
        """The settings of an env ``config`` (``UavMecEnv.config``) that differ from the checkpoint's, as messages;
        empty when the planner serves that env."""
        return [
            f"{name}={config[name]} differs from the checkpoint's {name}={trained}"
            for name, trained in self.trained_settings.items()
            if config[name] != trained
        ]

    def evaluate(self, env: gym.Env, instance: dict[str, np.ndarray], seed: int | None = None) -> dict[str, Any]:
        base = env.unwrapped
        if not isinstance(base, UavMecEnv):
            raise ValueError(f"MecLearnedPlanner plans for UavMecEnv, got {type(base).__name__}")
        mismatches = self.mismatches(base.config)
        if mismatches:
            raise ValueError("; ".join(mismatches))

        def choose(obs: dict[str, np.ndarray]) -> int:
            action, _ = self.policy.predict(obs, deterministic=True)
            return int(np.asarray(action).reshape(-1)[0])

        saved_threads = th.get_num_threads()
        if self.threads is not None:
            th.set_num_threads(self.threads)
        try:
            # Through ``env`` itself, not its base: a wrapper that records the flight sees every step.
            return fly_choices(MecMoveChoice(env, **self.move_kwargs), instance, choose, seed)
        finally:
            th.set_num_threads(saved_threads)

    # ------------------------------------------------------------------ checkpoints
    def save(self, path: str | Path) -> Path:
        """Write a weights-only checkpoint (atomically)."""
        return write_checkpoint(
            path, self.policy, self.env_kwargs, self.metadata, planner=PLANNER_KIND, move_kwargs=self.move_kwargs
        )

    @classmethod
    def load(cls, path: str | Path) -> MecLearnedPlanner:
        """Load a checkpoint written by :meth:`save` (weights only: no code runs).

        :raises ValueError: when the file is missing, not an armait checkpoint, or not a move-choice planner
        """
        return cls.from_payload(read_checkpoint(path), str(path))

    @classmethod
    def from_payload(cls, payload: dict[str, Any], source: str = "checkpoint") -> MecLearnedPlanner:
        """The planner of a checkpoint already read by :func:`armait.checkpoint_io.read_checkpoint`.

        :param source: how errors name the checkpoint (its path)
        :raises ValueError: when it is not a complete move-choice planner checkpoint or its weights do not fit
        """
        if payload.get("planner") != PLANNER_KIND:
            raise ValueError(f"{source!r} is not a Case 1 ({PLANNER_KIND}) planner checkpoint")
        if not isinstance(payload.get("move_kwargs"), dict):
            raise ValueError(f"{source!r} is incomplete: it has no move_kwargs")
        env_kwargs, move_kwargs = dict(payload["env_kwargs"]), dict(payload["move_kwargs"])
        try:
            policy = make_mec_policy(env_kwargs, move_kwargs, dict(payload["policy_kwargs"]))
        except TypeError as error:  # an argument the env or the policy does not take
            raise ValueError(f"{source!r} records arguments its planner does not take: {error}") from error
        load_weights(policy, payload["state_dict"], source)
        policy.set_training_mode(False)
        return cls(policy, env_kwargs, move_kwargs, payload["metadata"])
