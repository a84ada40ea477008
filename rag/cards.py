"""Tool-library and algorithm-library cards, generated from the code so they can never disagree with it.

- An **env card** per registered environment (``armait_envs.ENV_IDS``): its declared ``PARAMS`` (ranges, units, docs)
and the
  observation and action spaces of a small instance.
- An **algorithm card** per trainer (T-GRPO, PPO, MaskablePPO, SAC, ...), per classical solver found in the
``armait_envs``
  package (every concrete :class:`armait_envs.baselines.Baseline`), and per association solver of a solver registry (the
  MEC matchings).

An env or algorithm whose module does not import is left out (and reported by :func:`unavailable`), so the planner
works with whatever part of the project is installed.
"""

from __future__ import annotations

import functools
import importlib
import inspect
import math
import pkgutil
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces

from armait_envs.params import Param

#: Integer count parameters (``n_*``) are shrunk to this for the probe instance, so probing stays cheap.
PROBE_COUNT = 3


@dataclass(frozen=True)
class EnvCard:
    """What the planner knows about one registered environment.

    :param env_id: the Gymnasium id.
    :param entry_point: ``module:Class``.
    :param env_class: the environment class.
    :param params: its declared constructor parameters.
    :param action_type: ``"discrete"`` (``MultiDiscrete`` with an action mask) or ``"continuous"`` (``Box``).
    :param masked: the observation carries an ``action_mask``.
    :param observation: key -> shape of the probe instance's observation.
    :param action_space: one-line description of the probe instance's action space.
    :param probe_kwargs: the kwargs of the probe instance.
    :param static_node_features: the class's ``N_STATIC_NODE_FEATURES`` (``None`` if it has none).
    :param summary: the first paragraph of the class docstring.
    """

    env_id: str
    entry_point: str
    env_class: type
    params: tuple[Param, ...]
    action_type: str
    masked: bool
    observation: dict[str, tuple[int, ...]]
    action_space: str
    probe_kwargs: dict[str, Any]
    static_node_features: int | None
    summary: str

    @property
    def param_map(self) -> dict[str, Param]:
        return {param.name: param for param in self.params}

    @property
    def doc_id(self) -> str:
        return f"tool:{self.env_id}"

    def text(self) -> str:
        """The card as the knowledge base stores it and the agent reads it."""
        probe = ", ".join(f"{name}={value}" for name, value in self.probe_kwargs.items()) or "defaults"
        lines = [
            f"Tool card: environment {self.env_id} ({self.entry_point})",
            self.summary,
            f"Action type: {self.action_type}"
            + (" with an action mask (action_mask in the observation)" if self.masked else ""),
            f"Observation of a small instance ({probe}):",
            *(f"- {key}: float32 Box of shape {shape}" for key, shape in self.observation.items()),
            f"Action space of that instance: {self.action_space}",
        ]
        if self.static_node_features is not None:
            lines.append(f"Static node features (N_STATIC_NODE_FEATURES): {self.static_node_features}")
        lines.append("Parameters (name = default unit, range: meaning):")
        lines.extend(f"- {param.describe()}" for param in self.params)
        return "\n".join(lines)


@dataclass(frozen=True)
class AlgorithmCard:
    """One trainer or solver of the algorithm library.

    :param name: short unique name.
    :param role: ``"trainer"``, ``"route solver"``, ``"policy baseline"`` or ``"association solver"``.
    :param target: ``module:attribute`` path (or ``module:REGISTRY[key]`` for a registry entry).
    :param action_types: the action types it serves.
    :param summary: what it does and when to use it.
    """

    name: str
    role: str
    target: str
    action_types: tuple[str, ...]
    summary: str
    tags: tuple[str, ...] = field(default=())

    @property
    def doc_id(self) -> str:
        return f"algorithm:{self.name}"

    def text(self) -> str:
        return "\n".join(
            [
                f"Algorithm card: {self.name} ({self.role}, {self.target})",
                f"Action types: {', '.join(self.action_types)}",
                self.summary,
                *([f"Keywords: {', '.join(self.tags)}"] if self.tags else []),
            ]
        )


#: Trainers the project can use, with the paper's reason to pick (or not pick) each. ``(name, target, action types,
#: why)``; the class docstring is appended when the class imports.
TRAINERS: tuple[tuple[str, str, tuple[str, ...], str], ...] = (
    (
        "tgrpo",
        "sb3_tgrpo:TGRPO",
        ("discrete", "continuous"),
        "T-GRPO, the paper's critic-free grouped on-policy method (Sec. III-C): G rollouts from one start, advantage "
        "= group-normalised return, PPO clipping plus a KL penalty. The recommended trainer for MAIT in both case "
        "studies (its group size per action type: the knowledge base's training rules).",
    ),
    (
        "ppo",
        "stable_baselines3:PPO",
        ("discrete", "continuous"),
        "Proximal Policy Optimization, an actor-critic baseline with a learned value function and GAE.",
    ),
    (
        "maskable_ppo",
        "sb3_contrib:MaskablePPO",
        ("discrete",),
        "PPO with invalid-action masking (reads the env's action_masks()), the actor-critic baseline for masked "
        "discrete routing.",
    ),
    (
        "a2c",
        "stable_baselines3:A2C",
        ("discrete", "continuous"),
        "Advantage actor-critic, the synchronous version of A3C; the paper's AC baseline family (Table III).",
    ),
    (
        "sac",
        "stable_baselines3:SAC",
        ("continuous",),
        "Soft actor-critic, off-policy maximum-entropy RL for continuous control; a baseline of the paper's Case 1.",
    ),
    (
        "ddpg",
        "stable_baselines3:DDPG",
        ("continuous",),
        "Deep deterministic policy gradient, off-policy continuous control; a baseline of the paper's Case 1.",
    ),
    (
        "td3",
        "stable_baselines3:TD3",
        ("continuous",),
        "Twin delayed DDPG, off-policy continuous control with clipped double Q-learning.",
    ),
)

#: Module-level registries of named solver functions: ``(module, registry attribute, role, action types)``.
SOLVER_REGISTRIES: tuple[tuple[str, str, str, tuple[str, ...]], ...] = (
    ("armait_envs.mec_matching", "MATCHINGS", "association solver", ("continuous",)),
)


def _first_paragraph(obj: Any) -> str:
    doc = inspect.getdoc(obj) or ""
    return " ".join(doc.split("\n\n", 1)[0].split())


def _resolve(entry_point: str) -> Any:
    module_name, _, attribute = entry_point.partition(":")
    return getattr(importlib.import_module(module_name), attribute)


def _probe_kwargs(params: tuple[Param, ...]) -> dict[str, Any]:
    kwargs = {}
    for param in params:
        if param.integer and param.name.startswith("n_") and isinstance(param.default, int):
            low = 1 if param.low is None else math.ceil(param.low)
            kwargs[param.name] = max(low, min(param.default, PROBE_COUNT))
    return kwargs


def space_shapes(space: spaces.Space) -> dict[str, tuple[int, ...]]:
    """Key -> shape of a ``Dict`` observation space (or ``{"obs": shape}`` for a single ``Box``)."""
    if isinstance(space, spaces.Dict):
        return {key: tuple(int(n) for n in sub.shape) for key, sub in space.spaces.items()}
    return {"obs": tuple(int(n) for n in space.shape)}


def describe_space(space: spaces.Space) -> str:
    """A one-line description of an action space (a ``Box``'s bounds per column when every row shares them)."""
    if isinstance(space, spaces.MultiDiscrete):
        return f"MultiDiscrete({space.nvec.tolist()})"
    if isinstance(space, spaces.Box):
        columns = space.shape[-1] if space.shape else 1
        low, high = space.low.reshape(-1, columns), space.high.reshape(-1, columns)
        if (low == low[0]).all() and (high == high[0]).all():
            low, high = low[0], high[0]
        bounds = f"low={np.round(low, 5).tolist()}, high={np.round(high, 5).tolist()}"
        return f"Box(shape={tuple(space.shape)}, {bounds}, dtype={space.dtype})"
    return repr(space)


def action_type_of(action_space: spaces.Space) -> str:
    """``"discrete"`` for (Multi)Discrete spaces, ``"continuous"`` for ``Box``."""
    if isinstance(action_space, (spaces.MultiDiscrete, spaces.Discrete)):
        return "discrete"
    if isinstance(action_space, spaces.Box):
        return "continuous"
    raise ValueError(f"unsupported action space {action_space!r}")


def instantiate(card: EnvCard, env_kwargs: Mapping[str, Any]) -> Any:
    """Build the card's environment with ``env_kwargs`` (its own validation raises ``ValueError``)."""
    return card.env_class(**dict(env_kwargs))


def episode_horizon(env: Any) -> int:
    """The most decision steps one episode can take: the upper bound of the ``step`` observation."""
    step_space = env.observation_space["step"]
    return int(math.ceil(float(np.max(step_space.high))))


def _build_env_card(env_id: str, entry_point: str) -> EnvCard:
    env_class = _resolve(entry_point)
    params = tuple(env_class.PARAMS)
    probe_kwargs = _probe_kwargs(params)
    env = env_class(**probe_kwargs)
    try:
        observation = space_shapes(env.observation_space)
        action_space = env.action_space
    finally:
        env.close()
    return EnvCard(
        env_id=env_id,
        entry_point=entry_point,
        env_class=env_class,
        params=params,
        action_type=action_type_of(action_space),
        masked="action_mask" in observation,
        observation=observation,
        action_space=describe_space(action_space),
        probe_kwargs=probe_kwargs,
        static_node_features=getattr(env_class, "N_STATIC_NODE_FEATURES", None),
        summary=_first_paragraph(env_class),
    )


@functools.lru_cache(maxsize=1)
def _env_cards() -> tuple[tuple[EnvCard, ...], tuple[str, ...]]:
    import armait_envs

    cards, missing = [], []
    for env_id, entry_point in armait_envs.ENV_IDS.items():
        try:
            cards.append(_build_env_card(env_id, entry_point))
        except ImportError as error:
            missing.append(f"{env_id}: {error}")
    return tuple(cards), tuple(missing)


def env_cards() -> tuple[EnvCard, ...]:
    """One card per registered environment whose module imports."""
    return _env_cards()[0]


def env_card(env_id: str) -> EnvCard:
    """The card of ``env_id``.

    :raises ValueError: if the id is not registered or its module does not import.
    """
    for card in env_cards():
        if card.env_id == env_id:
            return card
    known = [card.env_id for card in env_cards()]
    raise ValueError(f"env_id {env_id!r} is not an available environment; available: {known}")


def _solver_cards() -> list[AlgorithmCard]:
    import armait_envs
    from armait_envs.baselines import Baseline, PolicyBaseline, RouteSolver

    found: dict[str, type] = {}
    for module_info in pkgutil.iter_modules(armait_envs.__path__):
        try:
            module = importlib.import_module(f"armait_envs.{module_info.name}")
        except ImportError:
            continue
        for _, obj in inspect.getmembers(module, inspect.isclass):
            if issubclass(obj, Baseline) and not inspect.isabstract(obj) and obj.__module__ == module.__name__:
                found[f"{obj.__module__}:{obj.__qualname__}"] = obj
    cards = []
    for target, cls in sorted(found.items()):
        if issubclass(cls, RouteSolver):
            role, action_types = "route solver", ("discrete",)
        elif issubclass(cls, PolicyBaseline):
            role, action_types = "policy baseline", ("continuous",)
        else:
            role, action_types = "baseline", ("discrete", "continuous")
        cards.append(
            AlgorithmCard(
                name=f"solver_{getattr(cls, 'name', cls.__name__)}",
                role=role,
                target=target,
                action_types=action_types,
                summary=_first_paragraph(cls),
                tags=("classical baseline", "no training"),
            )
        )
    for module_name, registry_name, role, action_types in SOLVER_REGISTRIES:
        try:
            registry = getattr(importlib.import_module(module_name), registry_name)
        except (ImportError, AttributeError):
            continue
        for key, function in registry.items():
            cards.append(
                AlgorithmCard(
                    name=f"{role.split()[0]}_{key}",
                    role=role,
                    target=f"{module_name}:{registry_name}[{key!r}]",
                    action_types=action_types,
                    summary=_first_paragraph(function),
                    tags=("task offloading", "resource allocation", "matching"),
                )
            )
    return cards


@functools.lru_cache(maxsize=1)
def _algorithm_cards() -> tuple[tuple[AlgorithmCard, ...], tuple[str, ...]]:
    cards, missing = [], []
    for name, target, action_types, why in TRAINERS:
        try:
            docstring = _first_paragraph(_resolve(target))
        except (ImportError, AttributeError) as error:
            missing.append(f"{name}: {error}")
            continue
        summary = why if not docstring else f"{why} Class docstring: {docstring}"
        cards.append(AlgorithmCard(name, "trainer", target, action_types, summary, ("reinforcement learning",)))
    cards.extend(_solver_cards())
    return tuple(cards), tuple(missing)


def algorithm_cards() -> tuple[AlgorithmCard, ...]:
    """One card per importable trainer, classical solver and association solver."""
    return _algorithm_cards()[0]


def unavailable() -> tuple[str, ...]:
    """The envs and trainers left out of the cards because their modules do not import, with the reason."""
    return _env_cards()[1] + _algorithm_cards()[1]
