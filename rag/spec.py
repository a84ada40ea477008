"""The design specification the agent produces (:class:`TaskSpec`), its self-verification, and the rl-zoo file.

:func:`verify_spec` is Algorithm 1's self-verification: the schema (pydantic), the env parameters against the env's
declared ranges and its own constructor checks, the constraints against the scenario card and the env, the output
head against the action space, and the architecture rule against the node count. Each failure is a
:class:`Finding` with a query hint, which the next round of rewriting and retrieval uses.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    StrictBool,
    StrictFloat,
    StrictInt,
    StrictStr,
    model_validator,
)

from armait_rag import cards
from armait_rag.scenarios import mission_scenario

Number = StrictInt | StrictFloat

#: Upper bounds of every count the planner writes, whoever wrote it (the mission reader, ``--set`` or an LLM),
#: checked before an env, a rollout buffer or a file is made. The env constructors have their own, looser bounds
#: (``armait_envs.params``); the tighter of the two applies (:func:`count_bound`). Why each value:
#:
#: - ``n_devices``/``max_devices``/``n_ues``/``max_ues``/``n_nodes`` 5000: T-GRPO's rollout buffer holds an
#:   ``(n_steps, n_envs, N + 1)`` mask with ``n_steps = N + M``, so memory grows with N^2 (about 12 GiB at 20,000);
#:   5000 keeps a planned run under 1 GiB of masks.
#: - ``n_uavs`` 64, ``n_slots`` 10,000: one token per UAV and one decision per slot; far above the paper (4, 60).
#: - ``n_envs`` 4096, ``batch_size`` 1e6, ``n_steps`` 1e6, ``n_epochs`` 1000, ``n_timesteps`` 1e10: a few orders
#:   above any recipe of the project (``zoo_configs/``), well below what exhausts a machine.
#: - ``group_size`` 1024 and ``max_tasks_per_uav``/``v_max`` 5000 for the same reasons.
#: - MAIT's sizes: ``n_layers`` and ``n_decoder_layers`` 48, ``d_model`` 1024, ``n_heads`` 64 (the paper's deepest
#:   stack has 15 layers, the shipped planners 6 at width 128); 48 layers at width 1024 are about 600M parameters,
#:   some 10 GB with Adam's state, the most one machine trains. ``max_steps`` (rows of the temporal table) 1e6, as
#:   ``n_steps``.
COUNT_BOUNDS: dict[str, int] = {
    "n_devices": 5000,
    "max_devices": 5000,
    "n_ues": 5000,
    "max_ues": 5000,
    "n_nodes": 5000,
    "n_uavs": 64,
    "n_slots": 10_000,
    "v_max": 5000,
    "max_tasks_per_uav": 5000,
    "n_envs": 4096,
    "n_timesteps": 10**10,
    "batch_size": 10**6,
    "n_epochs": 1000,
    "n_steps": 10**6,
    "group_size": 1024,
    "n_layers": 48,
    "n_decoder_layers": 48,
    "d_model": 1024,
    "n_heads": 64,
    "max_steps": 10**6,
}

#: Plausibility bounds of the physical quantities a mission states (canonical units of
#: :data:`armait_rag.mission.FIELDS`): a value above one is read as a typo or a unit slip and asked about, never planned
#: with.
MISSION_BOUNDS: dict[str, float] = {
    "area_m": 1e5,
    "area_width_m": 1e5,
    "area_height_m": 1e5,
    "storage_mb": 1e7,
    "battery_mah": 1e6,
    "battery_v": 1000.0,
    "uav_energy_j": 1e10,
    "speed_mps": 200.0,
    "height_m": 1e4,
    "data_mb_low": 1e6,
    "data_mb_high": 1e6,
    "task_kb_low": 1e7,
    "task_kb_high": 1e7,
    "cycles_low": 1e15,
    "cycles_high": 1e15,
    "max_distance_m": 1e5,
}


def count_bound(name: str, param: Any = None) -> int | float | None:
    """The upper bound of a count: the tighter of :data:`COUNT_BOUNDS` and the env parameter's own ``high``.

    :param name: the count's name (an env parameter, a mission field or a training field).
    :param param: the env's :class:`armait_envs.params.Param` of that name, if any.
    :return: the bound, or ``None`` when neither declares one.
    """
    bounds = [bound for bound in (COUNT_BOUNDS.get(name), getattr(param, "high", None)) if bound is not None]
    return min(bounds) if bounds else None


def check_counts(values: Mapping[str, Any], params: Mapping[str, Any] | None = None, where: str = "") -> None:
    """Refuse any count in ``values`` above its bound, before anything is sized by it.

    :param values: name -> value (env kwargs, ``--set`` overrides, training fields).
    :param params: the env's parameters by name, whose ``high`` also applies.
    :param where: prefix of the field name in the message (``"env_kwargs."``, ``"--set "``).
    :raises ValueError: naming the field, the value and the bound.
    """
    for name, value in values.items():
        bound = count_bound(name, (params or {}).get(name))
        if bound is None or isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        if not value <= bound:  # also refuses NaN
            raise ValueError(f"{where}{name}={value!r} is above its upper bound {bound:g}")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class StateSpace(_Strict):
    description: str = Field(min_length=1)
    observation: dict[str, list[int]]


class ActionSpace(_Strict):
    type: Literal["discrete", "continuous"]
    description: str = Field(min_length=1)
    space: str = Field(min_length=1)
    masked: bool


class Constraint(_Strict):
    name: str = Field(min_length=1)
    text: str = Field(min_length=1)
    env_param: str | None = None
    value: Number | None = None


def policy_names(kind: str) -> tuple[str, ...]:
    """The values the policy declares for one of its named choices, read from its modules, never copied here.

    :param kind: ``"encoder"`` (every registered encoder), ``"order"``, ``"encoding"`` or ``"node_state"``
    :return: the names
    """
    # imported here: the policy's modules bring torch and SB3, which reading a spec module does not need
    from armait_policies.encoders import encoder_names
    from armait_policies.extractor import ENCODINGS, NODE_STATES
    from armait_policies.ordering import ORDERS

    return {"encoder": encoder_names(), "order": ORDERS, "encoding": ENCODINGS, "node_state": NODE_STATES}[kind]


def _policy_name(kind: str) -> Any:
    """A string field that takes :func:`policy_names` of ``kind``, checked when a spec is validated and listed as the
    field's ``enum`` when its JSON schema is made."""

    def check(value: str) -> str:
        names = policy_names(kind)
        if value not in names:
            raise ValueError(f"{kind} must be one of {list(names)}, got {value!r}")
        return value

    def enum(schema: dict[str, Any]) -> None:
        schema["enum"] = list(policy_names(kind))

    return Annotated[StrictStr, AfterValidator(check), Field(json_schema_extra=enum)]


EncoderName = _policy_name("encoder")
OrderName = _policy_name("order")
EncodingName = _policy_name("encoding")
NodeStateName = _policy_name("node_state")


class ExtractorSpec(_Strict):
    """``MaitPolicy``'s ``extractor_kwargs`` that an architecture fixes; an unset one takes the policy's default."""

    locate_agents: StrictBool | None = None
    node_state: NodeStateName | None = None


class ModelSpec(_Strict):
    """The ``MaitPolicy`` to train; the fields of :data:`ARCHITECTURE_FIELDS` are those the architecture rule fixes.

    An unset optional field (``None``) is left out of ``policy_kwargs``, so the policy takes its default.
    """

    policy: Literal["MaitPolicy"] = "MaitPolicy"
    head: Literal["discrete_masked", "continuous_tanh"]
    n_layers: StrictInt = Field(ge=1, le=COUNT_BOUNDS["n_layers"])
    attention_ratio: Number = Field(ge=0.0, le=1.0)
    d_model: StrictInt = Field(ge=8, le=COUNT_BOUNDS["d_model"])
    n_heads: StrictInt = Field(ge=1, le=COUNT_BOUNDS["n_heads"])
    n_decoder_layers: StrictInt | None = Field(default=None, ge=0, le=COUNT_BOUNDS["n_decoder_layers"])
    extractor_kwargs: ExtractorSpec | None = None
    #: any registered encoder (:func:`armait_policies.encoders.register_encoder`), where the knowledge base's
    #: policy defaults or architecture name it
    encoder: EncoderName = "mait"
    order: OrderName = "hilbert"
    encoding: EncodingName = "cached"
    static_node_features: StrictInt | None = Field(default=None, ge=0)

    @model_validator(mode="after")
    def _heads_divide_width(self) -> ModelSpec:
        if self.d_model % self.n_heads:
            raise ValueError(f"d_model={self.d_model} must be divisible by n_heads={self.n_heads}")
        return self

    @model_validator(mode="after")
    def _mask_state_needs_cached_encoding(self) -> ModelSpec:
        # The policy refuses the pair only when it is built, after rl-zoo has started; say it at verification.
        from armait_policies.extractor import PER_INSTANCE_NODE_STATES  # imported here, as in policy_names

        state = None if self.extractor_kwargs is None else self.extractor_kwargs.node_state
        if state in PER_INSTANCE_NODE_STATES and self.encoding != "cached":
            raise ValueError(f"extractor_kwargs.node_state={state!r} needs encoding='cached', got {self.encoding!r}")
        return self


#: The :class:`ModelSpec` fields the architecture rule fixes (``armait_policies/architectures.yml``, ingested as the
#: ``kind: architecture`` rules): the keys a named architecture may set, and no others.
ARCHITECTURE_FIELDS = ("d_model", "n_heads", "n_layers", "attention_ratio", "n_decoder_layers", "extractor_kwargs")


class TrainingSpec(_Strict):
    algorithm: Literal["tgrpo"] = "tgrpo"
    action_type: Literal["discrete", "continuous"]
    group_size: StrictInt = Field(ge=2, le=COUNT_BOUNDS["group_size"])
    n_envs: StrictInt = Field(ge=2, le=COUNT_BOUNDS["n_envs"])
    n_timesteps: StrictInt = Field(ge=1, le=COUNT_BOUNDS["n_timesteps"])
    learning_rate: Number = Field(gt=0.0, le=1.0)
    n_epochs: StrictInt = Field(ge=1, le=COUNT_BOUNDS["n_epochs"])
    #: ``None``: the whole round is one minibatch
    batch_size: Annotated[StrictInt, Field(ge=1, le=COUNT_BOUNDS["batch_size"])] | None = None
    gamma: Number = Field(ge=0.0, le=1.0)
    clip_range: Number = Field(gt=0.0, le=1.0)
    kl_coef: Number = Field(ge=0.0)
    n_steps: StrictInt = Field(ge=1, le=COUNT_BOUNDS["n_steps"])
    # TGRPO's own options, where the knowledge base sets them (``None``: TGRPO's default)
    max_grad_norm: Annotated[Number, Field(gt=0.0)] | None = None
    distinct_first_actions: StrictBool | None = None
    process: StrictBool | str | None = None
    loss_aggregation: str | None = None

    @model_validator(mode="after")
    def _whole_groups(self) -> TrainingSpec:
        # imported here: the algorithm brings torch and SB3, which reading a spec module needs no more than its rules
        from sb3_tgrpo.buffers import PROCESS_MODES, check_whole_groups
        from sb3_tgrpo.tgrpo import LOSS_AGGREGATIONS

        check_whole_groups(self.n_envs, self.group_size)
        if self.process is not None and self.process not in PROCESS_MODES:
            raise ValueError(f"process must be one of {list(PROCESS_MODES)}, got {self.process!r}")
        if self.loss_aggregation is not None and self.loss_aggregation not in LOSS_AGGREGATIONS:
            raise ValueError(
                f"loss_aggregation must be one of {list(LOSS_AGGREGATIONS)}, got {self.loss_aggregation!r}"
            )
        if self.distinct_first_actions and self.action_type != "discrete":
            raise ValueError("distinct_first_actions needs a discrete action type (distinct first stops)")
        return self


class TaskSpec(_Strict):
    """A validated design: env, spaces, reward, constraints, MAIT architecture and T-GRPO training."""

    mission: str = Field(min_length=1)
    query: str = Field(min_length=1)
    #: a scenario of :mod:`armait_rag.scenarios` (the two case studies, and any one registered since)
    scenario: str
    objective: Literal["energy"]
    env_id: str
    env_kwargs: dict[str, Number]
    n_nodes: StrictInt = Field(ge=1, le=COUNT_BOUNDS["n_nodes"])
    state_space: StateSpace
    action_space: ActionSpace
    reward: str = Field(min_length=1)
    constraints: list[Constraint] = Field(min_length=1)
    model: ModelSpec
    training: TrainingSpec
    sources: list[str]
    #: env parameters the mission does not state that ``--paper-defaults`` filled with the paper's values; the
    #: planner sets it from its clarification step after acceptance, whatever a generator submits
    paper_defaults: dict[str, Number] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _registered_scenario(self) -> TaskSpec:
        mission_scenario(self.scenario)  # a ValueError naming it and the registered ones
        return self

    @model_validator(mode="after")
    def _bounded_counts(self) -> TaskSpec:
        # Before _check_env builds the env: its spaces and buffers are sized by these counts.
        check_counts(self.env_kwargs, where="env_kwargs.")
        return self


@dataclass(frozen=True)
class Finding:
    """One self-verification result.

    :param code: short machine-readable kind (``schema``, ``env_param``, ``constraint``, ``architecture``, ...).
    :param message: what is wrong, naming the field and the value.
    :param hint: words for the next round's rewritten query.
    :param blocking: ``False`` for a note that does not reject the spec.
    """

    code: str
    message: str
    hint: str = ""
    blocking: bool = True

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def rules_of(rules: list[tuple[str, dict[str, Any]]], kind: str, scenario: str | None = None) -> list[dict[str, Any]]:
    """The rules of one kind (and scenario, for scenario-specific kinds)."""
    return [
        rule for _, rule in rules if rule["kind"] == kind and (scenario is None or rule.get("scenario") == scenario)
    ]


def pick_architecture(rules: list[dict[str, Any]], scenario: str, n_nodes: int) -> dict[str, Any] | None:
    """The architecture rule of ``scenario`` whose node range holds ``n_nodes``.

    :param rules: the ``kind: architecture`` blocks (:func:`rules_of`).
    :param scenario: the spec's scenario.
    :param n_nodes: the spec's node count.
    :return: the rule (``architecture``, ``policy_kwargs``, ``why`` and its range), or ``None`` when none holds it.
    """
    for block in rules:
        for rule in block.get("rules", []):
            in_range = rule.get("min_nodes", 1) <= n_nodes <= rule.get("max_nodes", float("inf"))
            if rule.get("scenario") == scenario and in_range:
                return rule
    return None


def pick_by_action(rules: list[dict[str, Any]], action_type: str) -> dict[str, Any] | None:
    """The ``heads``/``training`` rule for an action type."""
    return next(
        (rule for block in rules for rule in block.get("rules", []) if rule["action_type"] == action_type), None
    )


def _check_env(spec: TaskSpec, card: cards.EnvCard) -> list[Finding]:
    findings = []
    params = card.param_map
    for name, value in spec.env_kwargs.items():
        if name not in params:
            findings.append(
                Finding(
                    "env_param",
                    f"env_kwargs.{name}={value!r} is not a parameter of {card.env_id}",
                    f"{card.env_id} parameters",
                )
            )
            continue
        try:
            params[name].check(value)
            check_counts({name: value}, params, where="env_kwargs.")
        except ValueError as error:
            findings.append(Finding("env_param", f"env_kwargs: {error}", f"{name} range {card.env_id}"))
    if not findings:
        try:
            env = cards.instantiate(card, spec.env_kwargs)
        except ValueError as error:
            return [Finding("env_param", f"{card.env_id} rejects env_kwargs: {error}", f"{card.env_id} parameters")]
        try:
            if cards.action_type_of(env.action_space) != spec.action_space.type:
                findings.append(
                    Finding(
                        "action_space",
                        f"action_space.type={spec.action_space.type!r} but {card.env_id} is {card.action_type}",
                        "action space",
                    )
                )
        finally:
            env.close()
    if spec.action_space.masked != card.masked:
        findings.append(
            Finding(
                "action_space",
                f"action_space.masked={spec.action_space.masked} but {card.env_id} "
                f"{'has' if card.masked else 'has no'} action mask",
                "action mask",
            )
        )
    if spec.training.action_type != card.action_type:
        findings.append(
            Finding(
                "training",
                f"training.action_type={spec.training.action_type!r} but {card.env_id} is {card.action_type}",
                f"T-GRPO {card.action_type} group size",
            )
        )
    return findings


def _check_scenario(spec: TaskSpec, rules: list[tuple[str, dict[str, Any]]], card: cards.EnvCard) -> list[Finding]:
    findings = []
    scenario_rules = rules_of(rules, "scenario", spec.scenario)
    if not scenario_rules:
        return [
            Finding("scenario", f"no scenario card for scenario={spec.scenario!r}", f"{spec.scenario} system model")
        ]
    scenario = scenario_rules[0]
    if spec.env_id != scenario["env_id"]:
        findings.append(
            Finding(
                "env_id",
                f"env_id={spec.env_id!r} but scenario {spec.scenario} uses {scenario['env_id']!r}",
                f"{spec.scenario} environment tool card",
            )
        )
    for name in scenario["critical"]:
        if name not in spec.env_kwargs:
            findings.append(Finding("critical", f"critical parameter {name} missing from env_kwargs", name))
    given = {constraint.name: constraint for constraint in spec.constraints}
    for block in rules_of(rules, "constraints", spec.scenario):
        for required in block["constraints"]:
            if required["name"] not in given:
                findings.append(
                    Finding(
                        "constraint",
                        f"constraint {required['name']!r} ({required['text']}) is missing",
                        f"{spec.scenario} {required['name'].replace('_', ' ')} constraint",
                    )
                )
    for constraint in spec.constraints:
        if constraint.env_param is not None and constraint.env_param not in card.param_map:
            findings.append(
                Finding(
                    "constraint",
                    f"constraint {constraint.name!r} refers to env_param="
                    f"{constraint.env_param!r}, which {card.env_id} does not have",
                    f"{card.env_id} parameters",
                )
            )
    return findings


def _check_model(spec: TaskSpec, rules: list[tuple[str, dict[str, Any]]]) -> list[Finding]:
    findings = []
    hint = "MAIT architecture rule attention Mamba layers node count"
    architecture = pick_architecture(rules_of(rules, "architecture"), spec.scenario, spec.n_nodes)
    if architecture is None:
        findings.append(
            Finding("architecture", f"no architecture rule covers n_nodes={spec.n_nodes} of {spec.scenario}", hint)
        )
    else:
        expected = architecture["policy_kwargs"]
        actual = spec.model.model_dump(include=set(ARCHITECTURE_FIELDS), exclude_none=True)
        wrong = [
            f"model.{key}={actual.get(key)!r} (rule: {expected[key]!r})"
            if key in expected
            else f"model.{key}={actual[key]!r} (the rule leaves it unset)"
            for key in ARCHITECTURE_FIELDS
            if actual.get(key) != expected.get(key)
        ]
        if wrong:
            findings.append(
                Finding(
                    "architecture",
                    f"{'; '.join(wrong)}: the rule for {spec.n_nodes} nodes of {spec.scenario} is "
                    f"{architecture['architecture']} ({architecture['why']})",
                    hint,
                )
            )
    head = pick_by_action(rules_of(rules, "heads"), spec.action_space.type)
    if head is not None and spec.model.head != head["head"]:
        findings.append(
            Finding(
                "head",
                f"model.head={spec.model.head!r} but a {spec.action_space.type} action space needs {head['head']!r}",
                "MAIT output head mask matrix",
            )
        )
    training = pick_by_action(rules_of(rules, "training"), spec.training.action_type)
    if training is not None and spec.training.group_size != training["group_size"]:
        findings.append(
            Finding(
                "training",
                f"group_size={spec.training.group_size} differs from the recommended "
                f"{training['group_size']} for {spec.training.action_type} T-GRPO",
                "T-GRPO group size",
                blocking=False,
            )
        )
    return findings


def verify_spec(
    candidate: Mapping[str, Any], rules: list[tuple[str, dict[str, Any]]]
) -> tuple[TaskSpec | None, list[Finding]]:
    """Validate a candidate spec (a plain mapping, e.g. an LLM's JSON) and check it against the env and the rules.

    :param candidate: the spec as data; it is validated, never executed.
    :param rules: ``(document id, rule)`` pairs of the knowledge base
    (:meth:`armait_rag.knowledge_base.KnowledgeBase.rules`).
    :return: the parsed spec (``None`` when the schema fails) and every finding; the spec is accepted when no
        finding is blocking.
    """
    from pydantic import ValidationError

    try:
        spec = TaskSpec.model_validate(dict(candidate))
    except ValidationError as error:
        findings = [
            Finding(
                "schema", f"{'.'.join(str(part) for part in item['loc']) or 'spec'}: {item['msg']}", "TaskSpec schema"
            )
            for item in error.errors()
        ]
        return None, findings
    try:
        card = cards.env_card(spec.env_id)
    except ValueError as error:
        return spec, [Finding("env_id", str(error), f"{spec.scenario} environment tool card")]
    findings = _check_env(spec, card) + _check_scenario(spec, rules, card) + _check_model(spec, rules)
    return spec, findings


def hyperparams(spec: TaskSpec) -> dict[str, Any]:
    """The rl-zoo hyperparameter mapping for ``python train.py --algo tgrpo -conf hyperparams.yml``.

    Plain literals only (no ``eval``-able strings); floats stay floats so PyYAML writes ``1.0e-05``-style values that
    ``yaml.safe_load`` reads back as floats.
    """
    model, training = spec.model, spec.training
    # The head follows from the action space and the policy is the section's own key: neither is a policy kwarg.
    policy_kwargs = model.model_dump(exclude={"policy", "head"}, exclude_none=True)
    policy_kwargs["attention_ratio"] = float(model.attention_ratio)
    section = {
        "n_envs": training.n_envs,
        "n_timesteps": training.n_timesteps,
        "policy": model.policy,
        "policy_kwargs": policy_kwargs,
        "env_kwargs": dict(spec.env_kwargs),
        "group_size": training.group_size,
        "learning_rate": float(training.learning_rate),
        "n_steps": training.n_steps,
        "batch_size": training.batch_size,
        "n_epochs": training.n_epochs,
        "gamma": float(training.gamma),
        "clip_range": float(training.clip_range),
        "kl_coef": float(training.kl_coef),
    }
    options = training.model_dump(include={"distinct_first_actions", "process", "loss_aggregation"}, exclude_none=True)
    if training.max_grad_norm is not None:
        options["max_grad_norm"] = float(training.max_grad_norm)
    return {spec.env_id: {**section, **options}}
