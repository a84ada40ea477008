"""The embedded offline generator: a deterministic, rule-based planner, not a language model.

It drives the same Haystack Agent and the same tools an LLM would, one tool call per step:

1. retrieve with the rewritten query (knowledge and algorithm libraries) and list the tool library;
2. for every rule kind the design needs but the retrieved documents do not yet hold (scenario card, spaces,
   constraints, architecture, heads, training, hyperparameters, policy defaults), retrieve again with a query
   targeted at that kind;
3. draft a :class:`armait_rag.spec.TaskSpec` from the structured query and the ``rules`` blocks of the *retrieved*
   documents only, and submit it;
4. when self-verification rejects it, rewrite the query from the findings' hints and go back to 1 (next round),
   up to the session's round limit.

Nothing is hard-coded about the case studies: the recommendations come from the knowledge documents' rules.
"""

from __future__ import annotations

import json
from typing import Any

from armait_rag import cards
from armait_rag.knowledge_base import parse_rules
from armait_rag.offline import quiet_haystack
from armait_rag.scenarios import mission_scenario
from armait_rag.session import Session
from armait_rag.spec import pick_architecture, pick_by_action, rules_of

quiet_haystack()  # before Haystack's first import, which reads the telemetry switch

from haystack import component  # noqa: E402
from haystack.dataclasses import ChatMessage, ToolCall  # noqa: E402

PLANNER_NAME = "armait-offline-planner"
#: Rule kinds a complete design needs, with the query that targets each (``scenario``-specific kinds are marked).
RULE_KINDS: dict[str, tuple[str, bool]] = {
    "scenario": ("{scenario} system model scenario", True),
    "spaces": ("state space action space and reward of the {scenario} task", True),
    "constraints": ("{scenario} energy resource and service constraints", True),
    "architecture": ("MAIT architecture rule attention and Mamba layers for {n_nodes} nodes", False),
    "heads": ("MAIT output head and mask matrix for {action_type} actions", False),
    "training": ("T-GRPO {action_type} trajectory training group size rollouts", False),
    "hyperparameters": ("T-GRPO hyperparameters learning rate clip range KL coefficient", False),
    "policy_defaults": ("MAIT embedding width d_model attention heads policy defaults", False),
}


def evidence_rules(session: Session) -> list[tuple[str, dict[str, Any]]]:
    """``(document id, rule)`` for every rules block in the documents retrieved so far."""
    return [(doc_id, rule) for doc_id, doc in session.evidence.items() for rule in parse_rules(doc.content or "")]


def _kind_present(rules: list[tuple[str, dict[str, Any]]], kind: str, scenario: str | None) -> bool:
    return bool(rules_of(rules, kind, scenario))


def missing_kinds(session: Session) -> list[str]:
    """Rule kinds the design needs that no retrieved document holds yet."""
    rules = evidence_rules(session)
    return [
        kind
        for kind, (_, specific) in RULE_KINDS.items()
        if not _kind_present(rules, kind, session.scenario if specific else None)
    ]


def _targeted_query(session: Session, kind: str) -> str:
    card = cards.env_card(session.env_id)
    template, _ = RULE_KINDS[kind]
    return template.format(
        scenario=mission_scenario(session.scenario).search_words,
        n_nodes=_n_nodes(session),
        action_type=card.action_type,
    )


def _n_nodes(session: Session) -> int:
    node_param = rules_of(session.rules, "scenario", session.scenario)[0]["node_param"]
    return int(session.env_kwargs[node_param])


def round_queries(session: Session) -> list[tuple[str, str]]:
    """This round's ``(query, library)`` searches: the rewritten mission in round 1, then the findings' hints."""
    if session.round == 1:
        return [(session.rewritten, "knowledge"), (session.rewritten, "algorithms")]
    hints = []
    for finding in session.submissions[-1]:
        if finding.blocking and finding.hint and finding.hint not in hints:
            hints.append(finding.hint)
    words = mission_scenario(session.scenario).search_words
    return [(f"{hint} for {words}", "knowledge") for hint in hints] or [(session.rewritten, "knowledge")]


def next_tool_call(session: Session) -> tuple[str, dict[str, Any]] | None:
    """The next ``(tool name, arguments)`` of Algorithm 1, or ``None`` when the round budget is spent."""
    if session.budget_spent():
        return None
    for query, library in round_queries(session):
        if query not in session.queries:
            session.queries.append(query)
        if not session.searched(query, library):
            return "search_knowledge", {"query": query, "library": library}
    if not session.tools_listed:
        return "list_tools", {}
    for kind in missing_kinds(session):
        query = _targeted_query(session, kind)
        if not session.searched(query, "knowledge"):
            return "search_knowledge", {"query": query, "library": "knowledge"}
    return "submit_spec", {"spec": draft_spec(session)}


def _constraints(rules: list[tuple[str, dict[str, Any]]], session: Session, card: cards.EnvCard) -> list[dict]:
    params = card.param_map
    constraints = []
    for block in rules_of(rules, "constraints", session.scenario):
        for item in block["constraints"]:
            name = item.get("env_param")
            value = session.env_kwargs.get(name, params[name].default if name in params else None)
            constraints.append({"name": item["name"], "text": item["text"], "env_param": name, "value": value})
    return constraints


def draft_spec(session: Session) -> dict[str, Any]:
    """A candidate spec from the structured query and the retrieved rules (left incomplete where rules are absent).

    It is plain data, submitted through ``submit_spec`` and verified there like any LLM output.
    """
    rules = evidence_rules(session)
    card = cards.env_card(session.env_id)
    scenario = next(iter(rules_of(rules, "scenario", session.scenario)), {})
    spaces = next(iter(rules_of(rules, "spaces", session.scenario)), {})
    n_nodes = int(session.env_kwargs.get(scenario.get("node_param", ""), 0)) or None
    architecture = pick_architecture(rules_of(rules, "architecture"), session.scenario, n_nodes or 0) or {}
    head = pick_by_action(rules_of(rules, "heads"), card.action_type) or {}
    training = pick_by_action(rules_of(rules, "training"), card.action_type) or {}
    hyper = pick_by_action(rules_of(rules, "hyperparameters"), card.action_type) or {}
    policy = next(iter(rules_of(rules, "policy_defaults")), {})
    env = cards.instantiate(card, session.env_kwargs)
    try:
        observation = {key: list(shape) for key, shape in cards.space_shapes(env.observation_space).items()}
        action_space, horizon = cards.describe_space(env.action_space), cards.episode_horizon(env)
    finally:
        env.close()
    group_size = training.get("group_size")
    model = {
        "head": head.get("head"),
        **policy.get("policy_kwargs", {}),
        **architecture.get("policy_kwargs", {}),
        "static_node_features": card.static_node_features,
    }
    spec_training = {
        "algorithm": training.get("algorithm"),
        "action_type": card.action_type,
        "group_size": group_size,
        "n_envs": group_size * hyper.get("n_groups", 1) if group_size else None,
        "n_timesteps": hyper.get("n_timesteps"),
        "n_steps": horizon,
        **hyper.get("values", {}),
    }
    used = {
        doc_id
        for doc_id, rule in rules
        if rule["kind"] in RULE_KINDS and rule.get("scenario", session.scenario) == session.scenario
    }
    draft = {
        "mission": session.query.mission,
        "query": session.queries[-1] if session.queries else session.rewritten,
        "scenario": session.scenario,
        "objective": session.query.objective,
        "env_id": scenario.get("env_id"),
        "env_kwargs": dict(session.env_kwargs),
        "n_nodes": n_nodes,
        "state_space": {"description": spaces.get("state_space"), "observation": observation},
        "action_space": {
            "type": card.action_type,
            "description": spaces.get("action_space"),
            "space": action_space,
            "masked": card.masked,
        },
        "reward": spaces.get("reward"),
        "constraints": _constraints(rules, session, card),
        "model": {key: value for key, value in model.items() if value is not None},
        "training": {key: value for key, value in spec_training.items() if value is not None},
        "sources": sorted(used) + [card.doc_id, f"algorithm:{training.get('algorithm', 'tgrpo')}"],
    }
    return {key: value for key, value in draft.items() if value is not None}


@component
class OfflinePlanner:
    """Haystack chat-generator protocol over :func:`next_tool_call` (accepts and ignores tools and kwargs).

    :param session: the run's shared state, updated by the tools between steps.
    """

    def __init__(self, session: Session) -> None:
        self.session = session
        self._calls = 0

    @component.output_types(replies=list[ChatMessage])
    def run(
        self,
        messages: list[ChatMessage],
        streaming_callback: Any = None,
        generation_kwargs: dict[str, Any] | None = None,
        *,
        tools: Any = None,
        tools_strict: bool | None = None,
    ) -> dict[str, list[ChatMessage]]:
        call = next_tool_call(self.session)
        meta = {"model": PLANNER_NAME, "usage": {"prompt_tokens": 0, "completion_tokens": 0, "total_tokens": 0}}
        if call is None:
            text = (
                "Accepted the submitted spec."
                if self.session.accepted is not None
                else f"No valid spec after {len(self.session.submissions)} rounds."
            )
            self.session.record("generate", generator=PLANNER_NAME, text=text)
            return {"replies": [ChatMessage.from_assistant(text=text, meta={**meta, "finish_reason": "stop"})]}
        self._calls += 1
        name, arguments = call
        self.session.record(
            "generate",
            generator=PLANNER_NAME,
            tool=name,
            arguments=arguments if name != "submit_spec" else "<draft spec>",
        )
        tool_call = ToolCall(tool_name=name, arguments=json.loads(json.dumps(arguments)), id=f"offline-{self._calls}")
        reply = ChatMessage.from_assistant(
            text=None, tool_calls=[tool_call], meta={**meta, "finish_reason": "tool_calls"}
        )
        return {"replies": [reply]}
