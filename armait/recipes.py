"""Named training recipes for the learned planners: env, T-GRPO and MAIT settings in one place.

A recipe is the whole configuration of one shipped checkpoint, so ``armait train-planner --recipe NAME`` reproduces it
from its seed. The recipes, and the T-GRPO arguments each case trains with, are data: the ``recipes`` and ``tgrpo``
sections of ``armait/configuration.yml`` (:mod:`armait.configuration`), which name their models in
``armait_policies/architectures.yml``, the one source of the recommended architecture. The CPU-sized model
(:data:`CPU_POLICY`, an attention-only encoder with one AM-style decoder layer and per-instance keys) is the default;
the paper's stacks are the named encoder configs :data:`PAPER_ENCODERS`.
"""

from __future__ import annotations

import ast
import math
import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from armait.configuration import Configuration, load_configuration, typed
from armait.scenarios import TRAINING_CASES
from armait_policies.architectures import load_architecture_rules

#: The named architectures and the rule that recommends one: ``armait_policies/architectures.yml``, which the planner
#: (``armait plan``) and the rl-zoo configs follow too.
ARCHITECTURE_RULES = load_architecture_rules()
#: The recipes and the T-GRPO arguments of each case: ``armait/configuration.yml``.
CONFIGURATION = load_configuration()

#: The paper's encoder stacks (Sec. IV-B and V-B), for ``policy_kwargs`` overrides of :data:`CPU_POLICY`.
PAPER_ENCODERS: dict[str, dict[str, Any]] = {
    name: ARCHITECTURE_RULES.policy_kwargs(name) for name in ("mait-15-0.3", "mait-10-0.7")
}

#: The case studies a recipe trains for: every registered scenario's training cases (:mod:`armait.scenarios`).
CASES = TRAINING_CASES


def case_policy(case: str, architecture: str, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """``MaitPolicy`` arguments of a named architecture on a case's env, with the static node features the case's env
    gives (:attr:`armait.scenarios.TrainingCase.static_node_features`).

    :param case: one of :data:`CASES`.
    :param architecture: a name of ``armait_policies/architectures.yml``.
    :param extra: arguments over the architecture's; an ``extractor_kwargs`` mapping is merged into the
        architecture's.
    :raises ValueError: naming the known architectures.
    """
    policy = ARCHITECTURE_RULES.policy_kwargs(architecture)
    for key, value in (extra or {}).items():
        policy[key] = {**policy.get(key, {}), **value} if key == "extractor_kwargs" else value
    features = CASES[case].static_node_features
    return policy if features is None else {**policy, "static_node_features": features}


def data_collection_policy(architecture: str) -> dict[str, Any]:
    """``MaitPolicy`` arguments of a named architecture on the data-collection env's static node features."""
    return case_policy("data_collection", architecture)


#: The 3-layer CPU model (the rule's ``mait-cpu``) of the planners the 6-layer ones replaced.
CPU_POLICY: dict[str, Any] = data_collection_policy("mait-cpu")
#: The shipped planners' model: the rule's ``mait-cpu-6``.
DEEP_CPU_POLICY: dict[str, Any] = data_collection_policy("mait-cpu-6")

#: Recipe fields written by :meth:`Recipe.to_dict` only where set (not ``None``).
UNSET_OMITTED = ("imitation_expert", "imitation_learning_rate", "imitation_batch_size")

#: The recipe fields ``--set`` may change, with their types.
NUMERIC_FIELDS: dict[str, type] = {
    "group_size": int,
    "n_groups": int,
    "learning_rate": float,
    "final_learning_rate": float,
    "decay_timesteps": int,
    "n_validation": int,
    "imitation_episodes": int,
    "imitation_steps": int,
    "imitation_learning_rate": float,
    "imitation_batch_size": int,
    "symmetries": int,
}


@dataclass(frozen=True)
class Recipe:
    """One learned planner's training configuration: Case 2 (sequential construction) or Case 1 (move choice).

    :param name: the recipe's name
    :param env_kwargs: ``UavDataCollectionEnv`` arguments of the training instances
    :param group_size: G, rollouts per instance (with distinct forced first stops)
    :param n_groups: instances per round
    :param learning_rate: Adam's step size at the start of the run
    :param final_learning_rate: where set, the step size falls linearly from ``learning_rate`` to this value over the
        run's first ``decay_timesteps`` env steps and stays there; it changes between chunks (see
        :meth:`learning_rate_at`), so a resumed run follows the same schedule
    :param decay_timesteps: length of the decay in env steps
    :param policy_kwargs: ``MaitPolicy`` arguments
    :param tgrpo_kwargs: further ``TGRPO`` arguments
    :param n_validation: held-out validation instances for the learning curve
    :param case: ``"data_collection"`` (Case 2, ``UavDataCollectionEnv`` arguments), ``"mec"`` (Case 1, the
        ``UavMecEnv`` arguments, trained in :class:`armait_envs.mec_moves.MecMoveChoice`) or ``"mec-continuous"`` (Case
        1 in the paper's action space, geofenced displacements stepped in :class:`armait_envs.mec_batched.MecVecEnv`)
    :param move_kwargs: Case 1: the ``MecMoveChoice`` candidate set
    :param imitation_episodes: Case 1: episodes of an expert that warm-start the policy by behaviour cloning before
        T-GRPO
    :param imitation_steps: Adam steps of that behaviour cloning
    :param imitation_learning_rate: its Adam step size (``None``: :data:`armait.imitation.LEARNING_RATE`)
    :param imitation_batch_size: decisions per minibatch of it (``None``: :data:`armait.imitation.BATCH_SIZE`)
    :param imitation_expert: the expert cloned, one of the training case's ``experts`` (``None``: its first, the
        one-step pricing expert :func:`armait_envs.mec_moves.best_saving_choice` for ``"mec"``, ``greedy_move`` for
        ``"mec-continuous"``)
    :param symmetries: Case 2: member ``g`` of every group sees the group's instance under symmetry ``g % symmetries``
        of the square (:func:`armait_envs.data_collection.dihedral`; 1: none, 8: all eight), so a group's rollouts
        differ in their first stop and in the coordinates they see, and its mean return is still a baseline of one
        instance
    :param shared_state: ``"mec-continuous"`` only: the members of a group share one state at every slot
        (:class:`armait_envs.mec_batched.MecVecEnv`'s ``shared_state_group``), so the per-slot group baseline compares G
        actions in one state
    :param init_from: a planner checkpoint (``.pt``) whose weights start the run, relative to the working directory:
        an earlier recipe's output, ``runs/<recipe>/planner.pt``, where its recorded command writes it
        (docs/pretrained.md). A curriculum over N, since MAIT's weights do not depend on N (the temporal table is
        resized, see :func:`armait.training.initial_weights`)
    """

    name: str
    env_kwargs: dict[str, Any]
    group_size: int = 50
    n_groups: int = 4
    learning_rate: float = 1e-3
    final_learning_rate: float | None = None
    decay_timesteps: int = 0
    policy_kwargs: dict[str, Any] = field(default_factory=lambda: dict(CPU_POLICY))
    tgrpo_kwargs: dict[str, Any] = field(default_factory=dict)
    n_validation: int = 10
    init_from: str | None = None
    case: str = "data_collection"
    move_kwargs: dict[str, Any] = field(default_factory=dict)
    imitation_episodes: int = 0
    imitation_steps: int = 300
    imitation_expert: str | None = None
    imitation_learning_rate: float | None = None
    imitation_batch_size: int | None = None
    symmetries: int = 1
    shared_state: bool = False

    def __post_init__(self) -> None:
        if self.case not in CASES:
            raise ValueError(f"case must be one of {list(CASES)}, got {self.case!r}")
        case = CASES[self.case]
        if not 1 <= self.symmetries <= 8 or (self.symmetries > 1 and not case.symmetric):
            symmetric = [name for name, other in CASES.items() if other.symmetric]
            raise ValueError(f"symmetries must be in [1, 8] (above 1 for case {symmetric} only), got {self.symmetries}")
        if self.shared_state and not case.shares_state:
            sharing = [name for name, other in CASES.items() if other.shares_state]
            raise ValueError(f"shared_state is for case {sharing} only, got case={self.case!r}")
        if self.imitation_expert is not None and self.imitation_expert not in case.experts:
            raise ValueError(
                f"imitation_expert must be one of {list(case.experts)} for case {self.case!r}, "
                f"got {self.imitation_expert!r}"
            )

    def member_symmetries(self) -> list[int]:
        """The symmetry each env of the training VecEnv sees (groups are consecutive blocks of ``group_size``)."""
        return [(i % self.group_size) % self.symmetries for i in range(self.group_size * self.n_groups)]

    @property
    def n_devices(self) -> int:
        return int(self.env_kwargs["n_devices"])

    @property
    def horizon(self) -> int:
        """The most decisions one episode takes (T-GRPO's ``n_steps``), as the recipe's training case counts them."""
        return CASES[self.case].horizon(self)

    def learning_rate_at(self, timesteps: int, chunk_timesteps: int) -> float:
        """The step size of the chunk that starts after ``timesteps`` env steps: the linear decay evaluated at the
        chunk's midpoint (constant when no ``final_learning_rate`` is set)."""
        if self.final_learning_rate is None or self.decay_timesteps <= 0:
            return self.learning_rate
        done = min(1.0, (timesteps + chunk_timesteps / 2) / self.decay_timesteps)
        return self.learning_rate + done * (self.final_learning_rate - self.learning_rate)

    def tgrpo_arguments(self) -> dict[str, Any]:
        """Keyword arguments of ``TGRPO`` (besides policy, env and seed)."""
        arguments: dict[str, Any] = {
            "group_size": self.group_size,
            "n_steps": self.horizon,
            "learning_rate": self.learning_rate,
            **CONFIGURATION.tgrpo[CASES[self.case].tgrpo_profile],
            # the members of a symmetric group see one instance in different coordinates
            "check_shared_start": self.symmetries == 1,
        }
        arguments.update(self.tgrpo_kwargs)
        return arguments

    def to_dict(self) -> dict[str, Any]:
        """The recipe's fields, those of :data:`UNSET_OMITTED` only where set: a field added after runs were recorded
        leaves their recorded settings (state.json, experiment units, the recipe digests) as they were."""
        fields = asdict(self)
        return {key: value for key, value in fields.items() if value is not None or key not in UNSET_OMITTED}

    def with_overrides(self, assignments: list[str]) -> Recipe:
        """A copy with ``KEY=VALUE`` assignments applied: a field of :data:`NUMERIC_FIELDS`, ``env.NAME``,
        ``policy.NAME`` or ``tgrpo.NAME``, whose VALUE is a Python literal, ``init_from``, whose VALUE is a path, or
        ``imitation_expert``, whose VALUE is an expert's name.

        :raises ValueError: naming the assignment that is malformed or names no field
        """
        recipe = self
        for assignment in assignments:
            key, sep, text = assignment.partition("=")
            if not sep or not key:
                raise ValueError(f"--set expects KEY=VALUE, got {assignment!r}")
            try:
                value = ast.literal_eval(text)
            except (ValueError, SyntaxError):
                value = text
            section, dot, name = key.partition(".")
            tables = {"env": "env_kwargs", "policy": "policy_kwargs", "tgrpo": "tgrpo_kwargs"}
            if dot and section in tables:
                check_assignment(section, name, value, recipe.case, text)
                table = dict(getattr(recipe, tables[section]))
                table[name] = value
                recipe = replace(recipe, **{tables[section]: table})
            elif not dot and key == "init_from":
                # a path, never a literal: another seed's or folder's run starts the next stage of a curriculum
                if not text.strip():
                    raise ValueError("--set init_from must name a planner checkpoint (.pt), got ''")
                recipe = replace(recipe, init_from=text)
            elif not dot and key == "imitation_expert":
                recipe = replace(recipe, imitation_expert=text)  # __post_init__ names the case's experts
            elif not dot and key in NUMERIC_FIELDS:
                if isinstance(value, bool) or not isinstance(value, (int, float)) or value <= 0:
                    raise ValueError(f"--set {key} must be a positive number, got {text!r}")
                recipe = replace(recipe, **{key: check_field(key, value, text)})
            else:
                raise ValueError(
                    f"--set {key!r}: not a recipe field ({', '.join(NUMERIC_FIELDS)}, init_from, imitation_expert, "
                    "env.*, policy.*, tgrpo.*)"
                )
        # the products, once every assignment is in: their order must not matter
        recipe.check_budget(where="--set " if assignments else "")
        return recipe

    def n_tokens(self) -> int:
        """The tokens one observation holds, which the encoder attends over (the case's
        :meth:`~armait.scenarios.TrainingCase.n_tokens`)."""
        return CASES[self.case].n_tokens(self)

    def memory_estimate(self) -> dict[str, int]:
        """An estimate, in bytes, of what training this recipe holds at once, made from its settings alone (nothing is
        built), so that products of settings that are each within bounds but will not fit together are refused first.

        - ``parameters``: the weights (about ``12 d^2`` a layer: attention ``4 d^2``, the MLP ``8 d^2``), counted
          four times: weights, gradients and Adam's two moments, in float32;
        - ``activations``: what one minibatch of ``B`` decisions (``batch_size``, else the whole rollout) keeps for
          the backward pass, about ``16 d + 2 h L`` floats per token and layer over ``L`` tokens: the encoder's over
          every encoded instance (one per group and symmetry when encodings are cached, one per decision otherwise),
          the decoder's for one query per decision;
        - ``rollout``: the rollout buffer, about ``12 L`` floats per observation;
        - ``imitation``: the expert episodes a warm start holds (``imitation_episodes`` of ``horizon`` decisions).

        It is a conservative estimate of the order of magnitude, not a measurement: it is there to refuse products
        that are far out of reach (more layers times a wider model, more groups times more tokens).

        :return: ``parameter_count`` and the bytes of each part, and ``total``.
        """
        policy = self.policy_kwargs
        d = int(policy.get("d_model", 128))
        heads = int(policy.get("n_heads", 8))
        layers = int(policy.get("n_layers", 6))
        decoder = int(policy.get("n_decoder_layers") or 0)
        tokens = self.n_tokens()
        parameters = (layers + decoder) * (12 * d * d + 13 * d) + 4 * d * d  # + embeddings and heads
        n_envs = self.group_size * self.n_groups
        batch = self.tgrpo_arguments().get("batch_size") or n_envs * self.horizon
        cached = policy.get("encoding", "auto") in ("cached", "auto")  # auto: cached for Dict observations
        encoded = min(batch, self.n_groups * self.symmetries) if cached else batch
        per_token = 16 * d + 2 * heads * tokens
        estimate = {
            "parameter_count": parameters,
            "parameters": 16 * parameters,
            "activations": 4 * (encoded * tokens * layers + batch * decoder) * per_token + 8 * batch * tokens,
            "rollout": 4 * n_envs * self.horizon * tokens * 12,
            "imitation": 4 * self.imitation_episodes * self.horizon * tokens * 12 if CASES[self.case].experts else 0,
        }
        estimate["total"] = sum(value for key, value in estimate.items() if key != "parameter_count")
        return estimate

    def check_budget(self, where: str = "") -> None:
        """Refuse a recipe whose products of settings will not fit, before anything is built: the training envs
        (``group_size x n_groups``), their device slots, and the memory estimate (:meth:`memory_estimate`) against
        :func:`training_memory_limit`.

        :param where: prefix of the settings' names in the envs' messages (``"--set "``).
        :raises ValueError: naming the settings, their values and the bound.
        """
        from armait_envs.params import MAX_VEC_ENVS

        n_envs = self.group_size * self.n_groups
        sizes = f"{where}group_size={self.group_size} x n_groups={self.n_groups}"
        if n_envs > MAX_VEC_ENVS:
            raise ValueError(f"{sizes} = {n_envs:,} training envs, above the bound {MAX_VEC_ENVS:,}")
        CASES[self.case].check_vec_size(self, n_envs, sizes)
        estimate = self.memory_estimate()
        limit = training_memory_limit()
        if estimate["total"] > limit:
            policy = self.policy_kwargs
            settings = ", ".join(
                [
                    *(f"policy.{name}={policy[name]}" for name in ("n_layers", "d_model", "n_heads") if name in policy),
                    f"group_size={self.group_size}",
                    f"n_groups={self.n_groups}",
                    f"tgrpo.batch_size={self.tgrpo_arguments().get('batch_size')}",
                ]
            )
            gib = {name: f"{estimate[name] / 2**30:.2f} GiB" for name in estimate if name != "parameter_count"}
            raise ValueError(
                f"recipe {self.name!r} with {settings} ({self.n_tokens()} tokens per observation) would need about "
                f"{gib['total']} to train: {gib['parameters']} for {estimate['parameter_count'] / 1e6:.3g}M "
                f"parameters (with their gradients and Adam's moments), {gib['activations']} of activations, "
                f"{gib['rollout']} of rollouts, {gib['imitation']} of expert episodes; the limit is "
                f"{limit / 2**30:.3g} GiB ({MEMORY_LIMIT_ENV} raises it): make the model or the batch smaller"
            )


#: The bounds (lowest, highest) of the integer recipe fields ``--set`` may change (each also bounds what it
#: multiplies: :meth:`Recipe.check_budget` bounds the products). ``n_validation``: each instance is priced by PyVRP
#: and scored after every chunk; ``imitation_episodes``: the expert's episodes are held in memory.
INTEGER_BOUNDS: dict[str, tuple[int, int]] = {
    "group_size": (2, 1024),  # T-GRPO compares at least two rollouts; armait_rag.spec.COUNT_BOUNDS' group_size
    "n_groups": (1, 65_536),  # armait_envs.params.MAX_VEC_ENVS
    "decay_timesteps": (1, 10**10),  # armait.bounds.MAX_TIMESTEPS
    "n_validation": (1, 1000),
    "imitation_episodes": (1, 10_000),
    "imitation_steps": (1, 10**6),
    "imitation_batch_size": (1, 65_536),
    "symmetries": (1, 8),
}

#: The bounds (lowest, highest, whether the lowest is allowed) of the real-valued settings ``--set`` may give. Every
#: real value must be finite too: ``learning_rate=1e999`` is infinite, and a state.json that recorded it would
#: block the corrected rerun.
REAL_BOUNDS: dict[str, tuple[float, float, bool]] = {
    "learning_rate": (0.0, 1.0, False),
    "final_learning_rate": (0.0, 1.0, False),
    "imitation_learning_rate": (0.0, 1.0, False),
    "tgrpo.learning_rate": (0.0, 1.0, False),
    "tgrpo.max_grad_norm": (0.0, math.inf, False),
    "tgrpo.gamma": (0.0, 1.0, True),
    "tgrpo.clip_range": (0.0, math.inf, False),
    "tgrpo.kl_coef": (0.0, math.inf, True),
    "tgrpo.target_kl": (0.0, math.inf, False),
    "tgrpo.std_delta": (0.0, math.inf, False),
    "policy.attention_ratio": (0.0, 1.0, True),
    "policy.tanh_clipping": (0.0, math.inf, False),
    "policy.distance_bias": (0.0, 1000.0, True),  # armait.planner.MAX_DISTANCE_BIAS
}

#: What one training run may hold by :meth:`Recipe.memory_estimate`, unless :data:`MEMORY_LIMIT_ENV` says otherwise:
#: 8 GiB, above every recipe here (dc500 is the largest, at about 3.3 GiB) and below ``policy.n_layers=48`` with
#: ``policy.d_model=1024`` (about 11 GiB, which reached 4.5 GB in 17 s before it was refused).
DEFAULT_MEMORY_LIMIT = 8 * 2**30
#: The environment variable that sets that limit, in GiB (a machine with more memory, a larger GPU).
MEMORY_LIMIT_ENV = "ARMAIT_TRAINING_MEMORY_GB"


def training_memory_limit() -> int:
    """The bytes one training run may hold: ``$ARMAIT_TRAINING_MEMORY_GB`` GiB, else :data:`DEFAULT_MEMORY_LIMIT`.

    :raises ValueError: when the variable is not a positive finite number.
    """
    text = os.environ.get(MEMORY_LIMIT_ENV)
    if text is None or not text.strip():
        return DEFAULT_MEMORY_LIMIT
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{MEMORY_LIMIT_ENV} must be a positive number of GiB, got {text!r}")
    return int(value * 2**30)


def check_field(key: str, value: int | float, text: str) -> int | float:
    """Refuse a ``--set KEY=VALUE`` of a recipe field (:data:`NUMERIC_FIELDS`) outside its bounds.

    :param key: the field.
    :param value: the parsed value (a positive number).
    :param text: the value as given, for the message.
    :return: the value as the field's type.
    :raises ValueError: naming the field, the value and its bounds.
    """
    if not math.isfinite(value):
        raise ValueError(f"--set {key} must be finite, got {text!r}")
    if NUMERIC_FIELDS[key] is int:
        low, high = INTEGER_BOUNDS[key]
        if value != int(value):
            raise ValueError(f"--set {key} must be an integer, got {text!r}")
        if not low <= value <= high:
            raise ValueError(f"--set {key} must be an integer in [{low:,}, {high:,}], got {text!r}")
        return int(value)
    check_real(key, value, text)
    return float(value)


def check_real(key: str, value: Any, text: str) -> None:
    """Refuse a real-valued setting that is not finite, or outside :data:`REAL_BOUNDS`.

    :param key: the setting (``learning_rate``, ``tgrpo.max_grad_norm``).
    :param value: the parsed value; only numbers are checked (a bool or a string is the argument's own business).
    :param text: the value as given, for the message.
    :raises ValueError: naming the setting, the value and its bounds.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return
    if not math.isfinite(value):
        raise ValueError(f"--set {key} must be finite, got {text!r}")
    if key in REAL_BOUNDS:
        low, high, closed = REAL_BOUNDS[key]
        if not (low <= value if closed else low < value) or value > high:
            interval = f"{'[' if closed else '('}{low:g}, {high:g}{']' if math.isfinite(high) else ')'}"
            raise ValueError(f"--set {key} must be a finite number in {interval}, got {text!r}")


#: The smallest value of each size a ``--set policy.*`` or ``tgrpo.*`` may give; the largest are
#: :data:`armait_rag.spec.COUNT_BOUNDS`' (checked before anything is built: 100,000 layers took 15 GB and minutes to
#: fail).
SIZE_MINIMA: dict[str, int] = {
    "d_model": 8,
    "n_heads": 1,
    "n_layers": 1,
    "n_decoder_layers": 0,
    "max_steps": 1,
    "n_steps": 1,
    "batch_size": 1,
    "n_epochs": 1,
    "group_size": 2,
}


def _settable(section: str, case: str) -> dict[str, Any]:
    """What ``--set SECTION.NAME`` may name: the env's parameters by name (``env``), else the keyword arguments
    (``inspect.Parameter``) of ``MaitPolicy`` (``policy``) or ``TGRPO`` (``tgrpo``) that a recipe does not fix."""
    import inspect

    if section == "env":
        return CASES[case].env_params()
    if section == "policy":
        from armait_policies.policies import MaitPolicy

        return MaitPolicy.flat_parameters()
    else:
        from sb3_tgrpo import TGRPO

        # make_model passes these itself
        target, fixed = TGRPO.__init__, {"policy", "env", "seed", "device", "policy_kwargs", "_init_setup_model"}
    parameters = inspect.signature(target).parameters
    return {name: parameter for name, parameter in parameters.items() if name not in fixed | {"self"}}


def check_assignment(section: str, name: str, value: Any, case: str, text: str | None = None) -> None:
    """Refuse a ``--set SECTION.NAME=VALUE`` that names nothing or a size out of bounds, before anything is built.

    :param section: ``env``, ``policy`` or ``tgrpo``.
    :param name: the key in that section.
    :param value: the parsed value.
    :param case: the recipe's case (which env ``env.*`` configures).
    :param text: the value as given, for the messages (default: the value's ``repr``).
    :raises ValueError: naming the key, and the value and its bound where it is out of bounds.
    """
    from armait_rag.spec import check_counts

    key = f"{section}.{name}"
    settable = _settable(section, case)
    if name not in settable:
        raise ValueError(f"--set {key!r}: unknown {section} key; known: {', '.join(sorted(settable))}")
    check_real(key, value, repr(value) if text is None else text)
    if section == "env":
        check_counts({name: value}, settable, where="--set env.")
        return
    # None is a size where the argument takes it (TGRPO's batch_size: the whole rollout)
    if name not in SIZE_MINIMA or (value is None and "None" in str(settable[name].annotation)):
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < SIZE_MINIMA[name]:
        raise ValueError(f"--set {key} must be an integer >= {SIZE_MINIMA[name]}, got {value!r}")
    check_counts({name: value}, where=f"--set {section}.")


def recipes_of(configuration: Configuration) -> dict[str, Recipe]:
    """The recipes of a configuration's ``recipes`` section: each entry's fields, its model named by
    ``architecture`` with its ``policy_kwargs`` over it.

    :param configuration: the read file (:func:`armait.configuration.load_configuration`).
    :raises ValueError: naming the file, the recipe and the field that is unknown, missing or malformed, or the
        training case whose T-GRPO profile the file lacks.
    """
    profiles = {name: case.tgrpo_profile for name, case in CASES.items()}
    missing = {name: profile for name, profile in profiles.items() if profile not in configuration.tgrpo}
    if missing:
        raise ValueError(f"{configuration.source}: tgrpo lacks the profiles of the training cases {missing}")
    recipes = {}
    for name, entry in configuration.recipes.items():
        where = f"{configuration.source}: recipes.{name}"
        fields = dict(entry)
        if fields["case"] not in CASES:
            raise ValueError(f"{where}.case must be one of {sorted(CASES)}, got {fields['case']!r}")
        architecture, extra = fields.pop("architecture"), fields.pop("policy_kwargs", {})
        if not isinstance(extra, dict):
            raise ValueError(f"{where}.policy_kwargs must be a mapping of MaitPolicy arguments, got {extra!r}")
        try:
            policy = case_policy(fields["case"], architecture, extra)
        except ValueError as error:
            raise ValueError(f"{where}.architecture: {error}") from None
        recipes[name] = typed(Recipe, fields, where, name=name, policy_kwargs=policy)
    return recipes


#: Every recipe of ``armait/configuration.yml``, shipped or recorded (the file says which, and where its run is).
RECIPES: dict[str, Recipe] = recipes_of(CONFIGURATION)

#: The Case 1 move-choice policy (recipe ``mec100``): the rule's ``mait-mec-moves``, every feature encoded at every
#: step (``per_step``), since candidate tokens change at every decision.
MEC_POLICY: dict[str, Any] = dict(RECIPES["mec100"].policy_kwargs)
#: The continuous Case 1 policy (recipe ``mec100-continuous``): the rule's ``mait-mec-continuous``, exploring with a
#: pre-tanh std of e^-1, its decoder layers trained through ``torch.compile``.
MEC_CONTINUOUS_POLICY: dict[str, Any] = dict(RECIPES["mec100-continuous"].policy_kwargs)


def get_recipe(name: str) -> Recipe:
    """The recipe called ``name``.

    :raises ValueError: naming the known recipes
    """
    if name not in RECIPES:
        raise ValueError(f"recipe must be one of {sorted(RECIPES)}, got {name!r}")
    return RECIPES[name]
