"""The budgets of ``armait reproduce``, one frozen dataclass per kind of experiment, naming their MAIT architecture
(``armait_policies/architectures.yml``) instead of copying its keys. Their values are data: the ``budgets`` section of
``armait/configuration.yml``, one entry per experiment and scale, read by :func:`budgets_of`.

An experiment records its budget in its settings as :meth:`as_dict` (plain JSON), which is what its units and result
files read; the time-estimate speeds (``steps_per_s``, ``decode_s``) are rough measurements on the 2-core reference
machine (``paper``: extrapolated), used by ``--dry-run`` and ``--paper-scale`` only.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

from armait.configuration import Configuration, load_configuration, typed
from armait.outputs import plain
from armait_policies.architectures import load_architecture_rules

B = TypeVar("B")


@dataclass(frozen=True)
class RoutingBudget:
    """Table V and the storage figure (Case 2): the encoders trained by T-GRPO at ``train_n``, evaluated at ``eval_n``.

    :param train_n: devices of the training instances
    :param group_size: G, rollouts per instance
    :param n_groups: instances per round
    :param n_layers: encoder layers of every method (over ``architecture``'s other keys)
    :param timesteps: env steps per method and seed
    :param chunk: env steps between validations and saves
    :param n_validation: validation instances of the training curve
    :param validation_pyvrp_s: PyVRP's time per validation reference
    :param eval_n: devices of the held-out instances
    :param n_instances: held-out instances
    :param pyvrp_s: the PyVRP anchor's time per instance
    :param storage_paper_mb: the storage figure's capacities in the paper's range
    :param storage_binding_mb: its capacities where storage binds
    :param storage_instances: held-out instances per capacity
    :param storage_pyvrp_s: PyVRP's time per instance there
    :param steps_per_s: training speed, for the time estimate
    :param decode_s: seconds per greedy decode at ``eval_n``, for the time estimate
    :param architecture: the named architecture the methods' encoders take their width from
    """

    train_n: int
    group_size: int
    n_groups: int
    n_layers: int
    timesteps: int
    chunk: int
    n_validation: int
    validation_pyvrp_s: float
    eval_n: int
    n_instances: int
    pyvrp_s: float
    storage_paper_mb: tuple[float, ...]
    storage_binding_mb: tuple[float, ...]
    storage_instances: int
    storage_pyvrp_s: float
    steps_per_s: float
    decode_s: float
    architecture: str = "mait-cpu"

    def as_dict(self) -> dict[str, Any]:
        """The budget as the settings record it."""
        return plain(dataclasses.asdict(self))


@dataclass(frozen=True)
class ControlBudget:
    """Tables II and III (Case 1): every method trained on the MEC env with the same MAIT.

    :param env: the MEC env's arguments
    :param architecture: the MAIT every method shares
    :param timesteps: env steps per on-policy method and seed (whole rounds of its envs' episodes)
    :param chunk: env steps between held-out evaluations and saves
    :param n_instances: held-out instances
    :param learning_starts: at most this many steps before DDPG and SAC learn
    :param on_policy: what replaces A2C's, PPO's and T-GRPO's rl-zoo settings (``n_envs`` included)
    :param off_policy: what replaces DDPG's and SAC's rl-zoo settings below the paper's scale
    :param timesteps_of: env steps per run of the algorithms named here, where not ``timesteps`` (their chunk is the
        smaller of the two), for algorithms whose step costs far more here
    :param steps_per_s: training speeds (``on_policy``, ``off_policy``), for the time estimate
    :param encoder_kwargs: further ``encoder_kwargs`` of the MAIT (the smoke budget's small Mamba layers)
    """

    env: Mapping[str, int]
    architecture: str
    timesteps: int
    chunk: int
    n_instances: int
    learning_starts: int
    on_policy: Mapping[str, int] = field(default_factory=dict)
    off_policy: Mapping[str, int] = field(default_factory=dict)
    timesteps_of: Mapping[str, int] = field(default_factory=dict)
    steps_per_s: Mapping[str, float] = field(default_factory=dict)
    encoder_kwargs: Mapping[str, int] = field(default_factory=dict)

    def policy(self) -> dict[str, Any]:
        """The ``MaitPolicy`` arguments every method shares."""
        policy = load_architecture_rules().policy_kwargs(self.architecture)
        if self.encoder_kwargs:
            policy["encoder_kwargs"] = dict(self.encoder_kwargs)
        return policy

    def as_dict(self) -> dict[str, Any]:
        """The budget as the settings record it, the architecture's keywords as ``policy``."""
        fields = plain(dataclasses.asdict(self))
        del fields["encoder_kwargs"]
        return {**fields, "policy": self.policy()}


@dataclass(frozen=True)
class HighwayBudget:
    """The highway-env benchmark, in multiples of 1,024 env steps (one rollout of the PPO config, 8 envs x 128).

    :param timesteps: env steps per method and seed
    :param chunk: env steps between held-out evaluations and saves
    :param n_episodes: held-out episodes
    :param steps_per_s: training speed, for the time estimate
    """

    timesteps: int
    chunk: int
    n_episodes: int
    steps_per_s: float

    def as_dict(self) -> dict[str, Any]:
        """The budget as the settings record it."""
        return plain(dataclasses.asdict(self))


def budgets_of(experiment: str, cls: type[B], configuration: Configuration | None = None) -> dict[str, B]:
    """One experiment's budgets at every scale, from the configuration file.

    :param experiment: a key of the file's ``budgets`` section (``routing``, ``control``, ``highway``).
    :param cls: the experiment's budget dataclass.
    :param configuration: the read file (default: the shipped one).
    :return: scale (``smoke``, ``quick``, ``default``, ``paper``) -> budget.
    :raises ValueError: naming the experiment, the scale and the field that is missing or malformed.
    """
    configuration = configuration or load_configuration()
    if experiment not in configuration.budgets:
        raise ValueError(f"{configuration.source}: budgets.{experiment} is missing")
    return {
        scale: typed(cls, entry, f"{configuration.source}: budgets.{experiment}.{scale}")
        for scale, entry in configuration.budgets[experiment].items()
    }
