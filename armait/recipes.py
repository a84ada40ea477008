"""Named training recipes for the learned planners: env, T-GRPO and MAIT settings in one place.

A recipe is the whole configuration of one shipped checkpoint, so ``armait train-planner --recipe NAME`` reproduces it
from its seed. The CPU-sized model (:data:`CPU_POLICY`, an attention-only encoder with one AM-style decoder layer and
per-instance keys) is the default; the paper's stacks are the named encoder configs :data:`PAPER_ENCODERS`. Both come
from ``armait_policies/architectures.yml``, the one source of the recommended architecture.
"""

from __future__ import annotations

import ast
import math
import os
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from armait_policies.architectures import load_architecture_rules
from envs.data_collection import UavDataCollectionEnv
from envs.mec_moves import N_CANDIDATE_FEATURES

#: The named architectures and the rule that recommends one: ``armait_policies/architectures.yml``, which the planner
#: (``armait plan``) and the rl-zoo configs follow too.
ARCHITECTURE_RULES = load_architecture_rules()

#: The paper's encoder stacks (Sec. IV-B and V-B), for ``policy_kwargs`` overrides of :data:`CPU_POLICY`.
PAPER_ENCODERS: dict[str, dict[str, Any]] = {
    name: ARCHITECTURE_RULES.policy_kwargs(name) for name in ("mait-15-0.3", "mait-10-0.7")
}


def data_collection_policy(architecture: str) -> dict[str, Any]:
    """``MaitPolicy`` arguments of a named architecture on the data-collection env's static node features."""
    return {
        **ARCHITECTURE_RULES.policy_kwargs(architecture),
        "static_node_features": UavDataCollectionEnv.N_STATIC_NODE_FEATURES,
    }


#: The 3-layer CPU model (the rule's ``mait-cpu``) of the planners the 6-layer ones replaced.
CPU_POLICY: dict[str, Any] = data_collection_policy("mait-cpu")
#: The shipped planners' model: the rule's ``mait-cpu-6``.
DEEP_CPU_POLICY: dict[str, Any] = data_collection_policy("mait-cpu-6")

#: The training instances of the sector planners: one sweep sector of a uniform instance of 500 to 5,000 devices,
#: flown by one UAV as :mod:`armait.decomposition` flies it; 192 token slots hold every sector (120 to 185 devices).
SECTOR_ENV: dict[str, Any] = {"n_devices": 192, "n_uavs": 1, "layout": "sectors"}

#: The case studies a recipe trains for.
CASES = ("data_collection", "mec", "mec-continuous")

#: The Case 1 move-choice policy: the rule's ``mait-mec-moves``; candidate tokens change at every decision, so every
#: feature is encoded at every step (``per_step``).
MEC_POLICY: dict[str, Any] = {
    **ARCHITECTURE_RULES.policy_kwargs("mait-mec-moves"),
    "encoding": "per_step",
    "static_node_features": N_CANDIDATE_FEATURES,
}

#: The continuous Case 1 policy: the rule's ``mait-mec-continuous`` (per-instance UE encodings, the slot's tasks as
#: pair features), exploring with a pre-tanh std of e^-1 around a mean that starts at hovering. Its decoder layers
#: train through ``torch.compile`` (the recipe's minibatches are balanced, so they hold equal instance blocks).
_MEC_CONTINUOUS = ARCHITECTURE_RULES.policy_kwargs("mait-mec-continuous")
MEC_CONTINUOUS_POLICY: dict[str, Any] = {
    **_MEC_CONTINUOUS,
    "extractor_kwargs": {**_MEC_CONTINUOUS["extractor_kwargs"], "compile_decoder": True},
    "log_std_init": -1.0,
}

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
        ``UavMecEnv`` arguments, trained in :class:`envs.mec_moves.MecMoveChoice`) or ``"mec-continuous"`` (Case 1 in
        the paper's action space, geofenced displacements stepped in :class:`envs.mec_batched.MecVecEnv`)
    :param move_kwargs: Case 1: the ``MecMoveChoice`` candidate set
    :param imitation_episodes: Case 1: episodes of the one-step pricing expert
        (:func:`envs.mec_moves.best_saving_choice`) that warm-start the policy by behaviour cloning before T-GRPO
    :param imitation_steps: Adam steps of that behaviour cloning
    :param symmetries: Case 2: member ``g`` of every group sees the group's instance under symmetry ``g % symmetries``
        of the square (:func:`envs.data_collection.dihedral`; 1: none, 8: all eight), so a group's rollouts differ in
        their first stop and in the coordinates they see, and its mean return is still a baseline of one instance
    :param shared_state: ``"mec-continuous"`` only: the members of a group share one state at every slot
        (:class:`envs.mec_batched.MecVecEnv`'s ``shared_state_group``), so the per-slot group baseline compares G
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
    symmetries: int = 1
    shared_state: bool = False

    def __post_init__(self) -> None:
        if self.case not in CASES:
            raise ValueError(f"case must be one of {list(CASES)}, got {self.case!r}")
        if not 1 <= self.symmetries <= 8 or (self.symmetries > 1 and self.case != "data_collection"):
            raise ValueError(f"symmetries must be in [1, 8] (above 1 for data collection only), got {self.symmetries}")
        if self.shared_state and self.case != "mec-continuous":
            raise ValueError(f"shared_state is for case='mec-continuous' only, got case={self.case!r}")

    def member_symmetries(self) -> list[int]:
        """The symmetry each env of the training VecEnv sees (groups are consecutive blocks of ``group_size``)."""
        return [(i % self.group_size) % self.symmetries for i in range(self.group_size * self.n_groups)]

    @property
    def n_devices(self) -> int:
        return int(self.env_kwargs["n_devices"])

    @property
    def horizon(self) -> int:
        """The most decisions one episode takes (T-GRPO's ``n_steps``)."""
        if self.case == "mec-continuous":
            return int(self.env_kwargs.get("n_slots", 60))
        if self.case == "mec":
            turns = int(self.env_kwargs.get("n_uavs", 4)) * int(self.move_kwargs.get("passes", 1))
            return int(self.env_kwargs.get("n_slots", 60)) * turns + 1
        return self.n_devices + int(self.env_kwargs.get("n_uavs", 4)) + 1

    def learning_rate_at(self, timesteps: int, chunk_timesteps: int) -> float:
        """The step size of the chunk that starts after ``timesteps`` env steps: the linear decay evaluated at the
        chunk's midpoint (constant when no ``final_learning_rate`` is set)."""
        if self.final_learning_rate is None or self.decay_timesteps <= 0:
            return self.learning_rate
        done = min(1.0, (timesteps + chunk_timesteps / 2) / self.decay_timesteps)
        return self.learning_rate + done * (self.final_learning_rate - self.learning_rate)

    def tgrpo_arguments(self) -> dict[str, Any]:
        """Keyword arguments of ``TGRPO`` (besides policy, env and seed)."""
        arguments: dict[str, Any] = dict(
            group_size=self.group_size,
            n_steps=self.horizon,
            batch_size=None,
            n_epochs=1,
            learning_rate=self.learning_rate,
            gamma=1.0,
            # POMO's distinct first stops for routes; a slot's energy is known at every step of a trajectory, so
            # Case 1 takes process supervision instead (one first move is not a different start).
            distinct_first_actions=self.case == "data_collection",
            process="reward_to_go" if self.case.startswith("mec") else False,
            loss_aggregation="token",
            max_grad_norm=1.0,
            kl_coef=0.0,
            # the members of a symmetric group see one instance in different coordinates
            check_shared_start=self.symmetries == 1,
        )
        arguments.update(self.tgrpo_kwargs)
        return arguments

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def with_overrides(self, assignments: list[str]) -> Recipe:
        """A copy with ``KEY=VALUE`` assignments applied: a field of :data:`NUMERIC_FIELDS`, ``env.NAME``,
        ``policy.NAME`` or ``tgrpo.NAME``; VALUE is a Python literal.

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
            elif not dot and key in NUMERIC_FIELDS:
                if isinstance(value, bool) or not isinstance(value, (int, float)) or value <= 0:
                    raise ValueError(f"--set {key} must be a positive number, got {text!r}")
                recipe = replace(recipe, **{key: check_field(key, value, text)})
            else:
                raise ValueError(
                    f"--set {key!r}: not a recipe field ({', '.join(NUMERIC_FIELDS)}, env.*, policy.*, tgrpo.*)"
                )
        # the products, once every assignment is in: their order must not matter
        recipe.check_budget(where="--set " if assignments else "")
        return recipe

    def n_tokens(self) -> int:
        """The tokens one observation holds, which the encoder attends over: the devices, the depot and the UAV
        (data collection), the candidate moves (``mec``) or the UEs and UAVs (``mec-continuous``)."""
        if self.case == "mec":
            fractions = self.move_kwargs.get("distance_fractions", (0.5, 1.0))
            return int(self.move_kwargs.get("n_headings", 16)) * len(fractions) + 1
        if self.case == "mec-continuous":
            return int(self.env_kwargs.get("n_ues", 100)) + int(self.env_kwargs.get("n_uavs", 4))
        return self.n_devices + 2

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
            "imitation": 4 * self.imitation_episodes * self.horizon * tokens * 12 if self.case.startswith("mec") else 0,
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
        from envs.params import MAX_VEC_CELLS, MAX_VEC_ENVS

        n_envs = self.group_size * self.n_groups
        sizes = f"{where}group_size={self.group_size} x n_groups={self.n_groups}"
        if n_envs > MAX_VEC_ENVS:
            raise ValueError(f"{sizes} = {n_envs:,} training envs, above the bound {MAX_VEC_ENVS:,}")
        if self.case == "data_collection" and n_envs * self.n_devices > MAX_VEC_CELLS:
            raise ValueError(
                f"{sizes} envs of env.n_devices={self.n_devices} = {n_envs * self.n_devices:,} device slots, above "
                f"the bound {MAX_VEC_CELLS:,}"
            )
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
    "group_size": (2, 1024),  # T-GRPO compares at least two rollouts; rag.spec.COUNT_BOUNDS' group_size
    "n_groups": (1, 65_536),  # envs.params.MAX_VEC_ENVS
    "decay_timesteps": (1, 10**10),  # armait.bounds.MAX_TIMESTEPS
    "n_validation": (1, 1000),
    "imitation_episodes": (1, 10_000),
    "imitation_steps": (1, 10**6),
    "symmetries": (1, 8),
}

#: The bounds (lowest, highest, whether the lowest is allowed) of the real-valued settings ``--set`` may give. Every
#: real value must be finite too: ``learning_rate=1e999`` is infinite, and a state.json that recorded it would
#: block the corrected rerun.
REAL_BOUNDS: dict[str, tuple[float, float, bool]] = {
    "learning_rate": (0.0, 1.0, False),
    "final_learning_rate": (0.0, 1.0, False),
    "tgrpo.learning_rate": (0.0, 1.0, False),
    "tgrpo.max_grad_norm": (0.0, math.inf, False),
    "tgrpo.gamma": (0.0, 1.0, True),
    "tgrpo.clip_range": (0.0, math.inf, False),
    "tgrpo.kl_coef": (0.0, math.inf, True),
    "tgrpo.target_kl": (0.0, math.inf, False),
    "tgrpo.std_delta": (0.0, math.inf, False),
    "policy.attention_ratio": (0.0, 1.0, True),
    "policy.tanh_clipping": (0.0, math.inf, False),
    "policy.distance_bias": (0.0, 1000.0, True),  # armait.prior.MAX_DISTANCE_BIAS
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
#: :data:`rag.spec.COUNT_BOUNDS`' (checked before anything is built: 100,000 layers took 15 GB and minutes to fail).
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
        if case == "data_collection":
            return {param.name: param for param in UavDataCollectionEnv.PARAMS}
        from envs.mec import UavMecEnv

        return {param.name: param for param in UavMecEnv.PARAMS}
    if section == "policy":
        from armait_policies.policies import MaitPolicy

        target, fixed = MaitPolicy.__init__, {"observation_space", "action_space", "lr_schedule"}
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
    from rag.spec import check_counts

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


def annealed(
    name: str, n_devices: int, init_from: str, decay_timesteps: int, learning_rate: float = 2e-4, **fields: Any
) -> Recipe:
    """A fine-tune stage (M = 4) from a snapshot whose step size falls linearly from ``learning_rate`` to 1e-5."""
    return Recipe(
        name,
        {"n_devices": n_devices, "n_uavs": 4},
        learning_rate=learning_rate,
        final_learning_rate=1e-5,
        decay_timesteps=decay_timesteps,
        init_from=init_from,
        **fields,
    )


#: Every recipe here is shipped or recorded: a shipped checkpoint's, or one whose run's state is kept in
#: training_state/<name>_state.json (or whose next run docs/scale.md records), with its command in docs/pretrained.md,
#: docs/benchmarks.md (docs/log/benchmarks.md) or docs/scale.md. What each run found is in docs/log/recipes.md.
RECIPES: dict[str, Recipe] = {
    # Shipped: dc50.pt, and with dc100-l6 and dc200-l6, dc100.pt and dc200.pt (the 6-layer curriculum over N).
    "dc50-l6": Recipe(
        "dc50-l6",
        {"n_devices": 50, "n_uavs": 4},
        final_learning_rate=1e-5,
        decay_timesteps=30_000_000,
        policy_kwargs=dict(DEEP_CPU_POLICY),
    ),
    "dc100-l6": annealed("dc100-l6", 100, "runs/dc50-l6/planner.pt", 14_000_000, policy_kwargs=dict(DEEP_CPU_POLICY)),
    "dc200-l6": annealed("dc200-l6", 200, "runs/dc100-l6/planner.pt", 2_000_000, policy_kwargs=dict(DEEP_CPU_POLICY)),
    # Recorded, not shipped: the MAIT hybrid mait-cpu-6-h67 on the same curriculum (stage 1 run; stages 2 and 3
    # are the next runs docs/scale.md records).
    "dc50-h67": Recipe(
        "dc50-h67",
        {"n_devices": 50, "n_uavs": 4},
        final_learning_rate=1e-5,
        decay_timesteps=30_000_000,
        policy_kwargs=data_collection_policy("mait-cpu-6-h67"),
    ),
    "dc100-h67": annealed(
        "dc100-h67",
        100,
        "runs/dc50-h67/planner.pt",
        14_000_000,
        policy_kwargs=data_collection_policy("mait-cpu-6-h67"),
    ),
    "dc200-h67": annealed(
        "dc200-h67", 200, "runs/dc100-h67/planner.pt", 2_000_000, policy_kwargs=data_collection_policy("mait-cpu-6-h67")
    ),
    # The sector planners: the N = 200 planners fine-tuned on the sweep sectors they plan above N = 200 (one UAV per
    # sector, envs.sectors.SectorSampler), the distance prior of dc200.pt kept in.
    "dcsec-l6": Recipe(
        "dcsec-l6",
        SECTOR_ENV,
        learning_rate=2e-4,
        final_learning_rate=1e-5,
        decay_timesteps=8_000_000,
        init_from="armait/checkpoints/dc200.pt",
        policy_kwargs=dict(DEEP_CPU_POLICY, distance_bias=3.0),
    ),
    "dcsec-h67": Recipe(
        "dcsec-h67",
        SECTOR_ENV,
        learning_rate=2e-4,
        final_learning_rate=1e-5,
        decay_timesteps=8_000_000,
        init_from="runs/dc200-h67/planner.pt",
        policy_kwargs=dict(data_collection_policy("mait-cpu-6-h67"), distance_bias=3.0),
    ),
    # Recorded, not shipped: the 6-layer planners fine-tuned with the distance prior trained in.
    "dc50-dar": annealed(
        "dc50-dar",
        50,
        "runs/dc50-l6/planner.pt",
        12_000_000,
        learning_rate=1e-4,
        policy_kwargs=dict(DEEP_CPU_POLICY, distance_bias=1.0),
    ),
    "dc100-dar": annealed(
        "dc100-dar",
        100,
        "runs/dc100-l6/planner.pt",
        5_000_000,
        learning_rate=1e-4,
        policy_kwargs=dict(DEEP_CPU_POLICY, distance_bias=1.0),
    ),
    # Recorded, not shipped: the 6-layer planners grown to 8 layers.
    "dc50-l8": annealed(
        "dc50-l8",
        50,
        "runs/dc50-l6/planner.pt",
        8_000_000,
        policy_kwargs=data_collection_policy("mait-cpu-8"),
    ),
    "dc100-l8": annealed(
        "dc100-l8",
        100,
        "runs/dc100-l6/planner.pt",
        4_000_000,
        policy_kwargs=data_collection_policy("mait-cpu-8"),
    ),
    # Recorded, not shipped: 10 layers from scratch.
    "dc50-l10": Recipe(
        "dc50-l10",
        {"n_devices": 50, "n_uavs": 4},
        learning_rate=5e-4,
        final_learning_rate=1e-5,
        decay_timesteps=26_000_000,
        policy_kwargs=data_collection_policy("mait-cpu-10"),
    ),
    # Recorded, not shipped: dc50-l6 annealed again with twice the instances per round.
    "dc50-l6-anneal": annealed(
        "dc50-l6-anneal",
        50,
        "runs/dc50-l6/planner.pt",
        8_000_000,
        learning_rate=1e-4,
        n_groups=8,
        policy_kwargs=dict(DEEP_CPU_POLICY),
    ),
    # Recorded: the replaced 3-layer planners (mait-cpu), stage 1 at N = 50 from scratch.
    "dc50-base": Recipe("dc50-base", {"n_devices": 50, "n_uavs": 4}),
    # Stage 2 of the 3-layer planners at N = 50.
    "dc50": Recipe("dc50", {"n_devices": 50, "n_uavs": 4}, learning_rate=2e-4, init_from="runs/dc50-base/planner.pt"),
    # Stage 2 at N = 100, from stage 1 (a curriculum over N).
    "dc100": Recipe(
        "dc100", {"n_devices": 100, "n_uavs": 4}, learning_rate=2e-4, init_from="runs/dc50-base/planner.pt"
    ),
    # Stage 3: each stage-2 planner annealed with twice the instances per round.
    "dc50-anneal": annealed("dc50-anneal", 50, "runs/dc50/planner.pt", 6_000_000, n_groups=8),
    "dc100-anneal": annealed("dc100-anneal", 100, "runs/dc100/planner.pt", 9_000_000, n_groups=8),
    # Recorded, not shipped: a longer stage 4 with more instances per update.
    "dc50-long": annealed("dc50-long", 50, "runs/dc50-anneal/planner.pt", 36_000_000, learning_rate=1e-4, n_groups=16),
    # N = 200 from the 3-layer N = 100 planner: the smallest N whose best plans fly two tours.
    "dc200": annealed("dc200", 200, "runs/dc100/planner.pt", 2_000_000),
    # N = 500 (three tours), from the N = 200 planner.
    "dc500": annealed("dc500", 500, "runs/dc200/planner.pt", 4_000_000, n_groups=2, learning_rate=1e-4),
    # Shipped: mec100.pt, Case 1 move choice (the pricing expert cloned, then T-GRPO).
    "mec100": Recipe(
        "mec100",
        {"n_ues": 100, "n_uavs": 4, "n_slots": 60},
        group_size=8,
        n_groups=4,
        learning_rate=1e-4,
        policy_kwargs=dict(MEC_POLICY),
        n_validation=10,
        case="mec",
        imitation_episodes=40,
    ),
    # Shipped: mec100-continuous.pt, Case 1 in the paper's action space (T-GRPO from scratch).
    "mec100-continuous": Recipe(
        "mec100-continuous",
        {"n_ues": 100, "n_uavs": 4, "n_slots": 60},
        group_size=16,
        n_groups=16,
        learning_rate=1e-3,
        policy_kwargs=dict(MEC_CONTINUOUS_POLICY),
        tgrpo_kwargs={"batch_size": 2048, "n_epochs": 2, "gamma": 0.7, "balanced_batches": True},
        n_validation=10,
        case="mec-continuous",
    ),
}


def get_recipe(name: str) -> Recipe:
    """The recipe called ``name``.

    :raises ValueError: naming the known recipes
    """
    if name not in RECIPES:
        raise ValueError(f"recipe must be one of {sorted(RECIPES)}, got {name!r}")
    return RECIPES[name]
