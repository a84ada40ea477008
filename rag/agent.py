"""Algorithm 1 (paper Sec. III-A) as a Haystack ``Agent`` over the knowledge base.

:func:`plan_mission` runs the whole workflow, every step observable in the trace:

1. receive and validate the mission; rewrite it into a structured query (:mod:`armait_rag.mission`);
2. clarify: read the scenario card, list the missing critical parameters and ask the user for them (or raise
   :class:`MissingParameters` when nobody can answer); range-check every stated value against the env;
3. run the Agent with the tools ``search_knowledge``, ``list_tools``, ``ask_user`` and ``submit_spec`` (the exit
   tool). ``submit_spec`` is the self-verification: a rejected spec is an error the generator sees, and the next
   round rewrites the query from the findings and retrieves again, for a bounded number of rounds;
4. return the accepted :class:`armait_rag.spec.TaskSpec` with the trace.

The generator is the offline planner (:mod:`armait_rag.planner`) or an OpenAI-compatible endpoint that falls back to it
(:mod:`armait_rag.llm`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from armait_rag import cards
from armait_rag.knowledge_base import LIBRARIES, KnowledgeBase
from armait_rag.llm import LLMConfig, build_chat_generator
from armait_rag.mission import MissionError, mission_words, parse_mission, rewrite, to_number
from armait_rag.offline import quiet_haystack
from armait_rag.scenarios import scenario_names
from armait_rag.session import AskFn, Question, Session
from armait_rag.spec import TaskSpec, check_counts, rules_of, verify_spec

quiet_haystack()  # before Haystack's first import, which reads the telemetry switch

from haystack.components.agents import Agent  # noqa: E402
from haystack.dataclasses import ChatMessage  # noqa: E402
from haystack.tools import Tool  # noqa: E402

#: Tool calls one agent run may make: each round needs about 12 (searches, list_tools, submit).
MAX_AGENT_STEPS = 40
SYSTEM_PROMPT = """You are the task-analysis agent of ARMAIT (Agentic RAG for multi-UAV trajectory planning).
Turn the user's mission into a design spec for a MAIT policy trained with T-GRPO on one of the project's
environments. Use the tools: search_knowledge (libraries: knowledge, tools, algorithms) to retrieve the scenario
model, the constraints, the MAIT architecture rule and the T-GRPO rules; list_tools for the environments' parameters;
ask_user only when a critical value is missing; then call submit_spec with the complete spec as JSON. submit_spec
verifies the spec; if it reports findings, retrieve what they point to and submit a corrected spec. The spec's JSON
schema is:
{schema}"""


class MissingParameters(MissionError):
    """Critical parameters are missing and nobody can be asked (``--non-interactive``).

    :param questions: one :class:`armait_rag.session.Question` per missing parameter.
    :param reason: why nobody answered them (say, input ended), or ``None`` when nobody could be asked.
    """

    def __init__(self, questions: list[Question], reason: str | None = None) -> None:
        self.questions = questions
        self.reason = reason
        listing = "; ".join(f"{q.name}: {q.prompt}" for q in questions)
        super().__init__(f"missing critical parameter(s) {[q.name for q in questions]}: {listing}")


class PlanningError(RuntimeError):
    """No spec passed self-verification within the round budget; the message lists the last findings."""


@dataclass(frozen=True)
class PlanResult:
    """An accepted spec and the trace of how it was reached."""

    spec: TaskSpec
    trace: dict[str, Any]


def _param_question(param: Any, env_id: str, issue: str | None = None, words: str = "") -> Question:
    """The question for env parameter ``param``: one the mission does not state (``issue`` ``None``; its default is
    the paper's value, which ``--paper-defaults`` may take, and ``words`` state that value in a mission), or one it
    states unclearly (``issue`` says how)."""

    def parse(raw: str) -> int | float:
        try:
            value = to_number(raw)
        except ValueError:
            raise ValueError(f"{param.name} must be a number, got {raw!r}") from None
        if param.integer and value.is_integer():
            value = int(value)
        param.check(value)
        check_counts({param.name: value}, {param.name: param})
        return value

    prompt = f"{param.describe()} [{env_id}; the default is the paper's value]"
    if issue:
        return Question(param.name, f"{issue}; give {param.name}: {prompt}", parse)
    return Question(param.name, prompt, parse, default=param.default, words=words)


def _choice_question(name: str, choices: tuple[str, ...], prompt: str) -> Question:
    def parse(raw: str) -> str:
        value = raw.strip().lower().replace(" ", "_")
        if value not in choices:
            raise ValueError(f"{name} must be one of {list(choices)}, got {raw!r}")
        return value

    return Question(name, f"{prompt} (one of {', '.join(choices)})", parse)


def _answer(questions: list[Question], ask: AskFn | None) -> dict[str, Any]:
    if not questions:
        return {}
    if ask is None:
        raise MissingParameters(questions)
    raw = ask(questions)
    return {question.name: question.parse(str(raw[question.name])) for question in questions}


def _resolve_choices(query: Any, overrides: dict[str, Any], ask: AskFn | None) -> dict[str, Any]:
    """Scenario and objective: from the mission, ``overrides``, or the user."""
    # --set fills what the mission does not say (a contradiction is refused), and is always taken out of the
    # overrides: they are env parameters from here on.
    stated = {"scenario": query.scenario, "objective": query.objective}
    choices = {name: overrides.pop(name, None) or stated[name] for name in stated}
    for name, value in choices.items():
        if stated[name] is not None and value != stated[name]:
            raise MissionError(
                f"--set {name}={value} contradicts the mission, which reads as {name} {stated[name]!r} "
                f"({query.sources.get(name, '')!r}): change the mission or drop the --set"
            )
    questions = []
    if choices["scenario"] is None:
        questions.append(_choice_question("scenario", scenario_names(), "Which scenario is this mission"))
    if choices["objective"] is None:
        issue = query.issue_for("objective")
        prompt = f"{issue.message}; what should the UAVs optimise" if issue else "What should the UAVs optimise"
        questions.append(_choice_question("objective", ("energy",), prompt))
    choices.update(_answer(questions, ask))
    if choices["scenario"] not in scenario_names():
        raise MissionError(f"scenario must be one of {list(scenario_names())}, got {choices['scenario']!r}")
    if choices["objective"] != "energy":
        raise MissionError(
            f"objective {choices['objective']!r} is not supported: the registered environments minimise energy"
        )
    return choices


def _battery_from_energy(
    query: Any, fields: Mapping[str, str], params: Mapping[str, Any], given: dict[str, Any]
) -> list[dict[str, Any]]:
    """A battery stated as energy (Wh, J) for an env that takes mAh at a voltage: the same energy in mAh.

    The env's battery energy is ``mAh / 1000 * V * 3600`` J, so converting at the stated (or the env's default)
    voltage keeps exactly the energy the mission gives; the conversion is listed in the trace.
    """
    if "uav_energy_j" not in query.values or "uav_energy_j" in fields:
        return []
    if not {"battery_mah", "battery_v"} <= set(params) or "battery_mah" in given:
        if "battery_mah" in given:
            query.notes.append(f"battery energy {query.sources.get('uav_energy_j')!r} not used: the mAh is stated")
        return []
    volts = float(given.get("battery_v", params["battery_v"].default))
    given["battery_mah"] = query.values["uav_energy_j"] / 3.6 / volts
    words = query.sources.get("uav_energy_j", "")
    query.notes.append(f"battery {words!r} = {given['battery_mah']:g} mAh at {volts:g} V (the env's battery_v)")
    return [{"field": "uav_energy_j", "env_param": "battery_mah", "value": given["battery_mah"], "words": words}]


def _check_collectable(given: Mapping[str, Any], read: list[dict[str, Any]]) -> None:
    """Refuse a mission whose devices hold more data than a UAV can store: a device's data is collected whole
    (the env masks a device whose data does not fit), so such a device could never be collected.

    :param given: the env parameters known so far.
    :param read: where each came from (``words``: the mission's words or ``--set``).
    :raises MissionError: naming both values and the words they came from.
    """
    if not {"storage_mb", "data_mb_high"} <= set(given) or given["data_mb_high"] <= given["storage_mb"]:
        return
    words = {item["env_param"]: item["words"] for item in read}
    raise MissionError(
        f"the mission contradicts itself: a device holds up to {float(given['data_mb_high']):g} MB of data "
        f"({words.get('data_mb_high', 'your answer')!r}) but a UAV stores only {float(given['storage_mb']):g} MB "
        f"({words.get('storage_mb', 'your answer')!r}), so that device's data could never be collected"
    )


def clarify(
    mission: str,
    kb: KnowledgeBase,
    overrides: Mapping[str, Any] | None = None,
    ask: AskFn | None = None,
    max_rounds: int = 3,
    paper_defaults: bool = False,
) -> Session:
    """Algorithm 1, lines 1-5: parse, rewrite, consult the scenario card and complete the critical parameters.

    :param mission: the plain-language mission.
    :param kb: the knowledge base (the scenario cards are read from it).
    :param overrides: values given outside the mission (``--set name=value``): env parameters, ``scenario``,
        ``objective``.
    :param ask: the user prompt; ``None`` raises :class:`MissingParameters` instead of asking.
    :param max_rounds: the round budget of the agent.
    :param paper_defaults: give each critical parameter the mission does not state the paper's value (the env's
        default) instead of asking for it; each is listed in the trace and noted. A value the mission states unclearly
        is still asked.
    :raises MissionError: on a bad mission, an unsupported objective or a value out of range (naming it).
    """
    if not 1 <= max_rounds <= 10:
        raise ValueError(f"max_rounds must be in [1, 10], got {max_rounds}")
    query = parse_mission(mission)
    overrides = dict(overrides or {})
    choices = _resolve_choices(query, overrides, ask)
    query.scenario, query.objective = choices["scenario"], choices["objective"]
    rewritten = rewrite(query)
    rules = kb.rules()
    scenario_rules = rules_of(rules, "scenario", query.scenario)
    if not scenario_rules:
        raise MissionError(f"the knowledge base has no scenario card for {query.scenario!r}; re-ingest it")
    scenario = scenario_rules[0]
    try:
        card = cards.env_card(scenario["env_id"])
    except ValueError as error:
        raise MissionError(f"scenario {query.scenario!r} needs {scenario['env_id']}: {error}") from error
    params = card.param_map
    unknown = sorted(set(overrides) - set(params))
    if unknown:
        raise MissionError(f"unknown parameter(s) {unknown} for {card.env_id}; known: {sorted(params)}")
    try:
        check_counts(overrides, params, where="--set ")
    except ValueError as error:
        raise MissionError(str(error)) from error
    fields = scenario["mission_fields"]
    given: dict[str, Any] = {}
    read: list[dict[str, Any]] = []
    for field_name, env_param in fields.items():
        if field_name in query.values and env_param in params:
            given[env_param] = query.values[field_name]
            read.append(
                {
                    "field": field_name,
                    "env_param": env_param,
                    "value": query.values[field_name],
                    "words": query.sources.get(field_name, ""),
                }
            )
    read.extend(_battery_from_energy(query, fields, params, given))
    # the sides of the area come in as area_m (noted when they differ) and an energy as the battery (noted above)
    unused = set(query.values) - {name for name, param in fields.items() if param in params}
    for name in sorted(unused - {"area_width_m", "area_height_m", "uav_energy_j"}):
        query.notes.append(f"{query.sources.get(name, name)!r} is not used: {card.env_id} has no parameter for it")
    unclear: dict[str, str] = {}
    for issue in query.issues:
        env_param = fields.get(issue.field)
        if env_param in params and env_param not in overrides:
            unclear.setdefault(env_param, issue.message)
        elif issue.field not in ("objective", "scenario"):
            query.notes.append(f"not used ({issue.field} is no parameter of {card.env_id}): {issue.message}")
    for name, value in overrides.items():
        if name in given and float(given[name]) != float(value):
            # --set fills what the mission leaves out or unclear; silently winning over it would plan a mission
            # other than the one written (and spec.yaml's mission text would still say the other value)
            words = next(item["words"] for item in read if item["env_param"] == name)
            raise MissionError(
                f"--set {name}={float(value):g} contradicts the mission's {words!r} ({name}={float(given[name]):g}): "
                f"change the mission or drop the --set"
            )
        given[name] = value
        read.append({"field": name, "env_param": name, "value": value, "words": "--set"})
    missing = [name for name in scenario["critical"] if name not in given and name not in unclear]
    taken = [name for name in missing if paper_defaults and params[name].default is not None]
    for name in taken:
        param = params[name]
        given[name] = param.default
        read.append({"field": name, "env_param": name, "value": param.default, "words": "--paper-defaults"})
        unit = f" {param.unit}" if param.unit else ""
        query.notes.append(
            f"{name} = {param.default:g}{unit}: the mission does not state it; the paper's value, taken by "
            f"--paper-defaults"
        )
    _check_collectable(given, read)  # before anyone is asked for what cannot help
    # each missing parameter's words state the paper's value, the sides of an area from the same phrase
    by_field = {field: params[env].default for field, env in fields.items() if env in params}
    field_of = {env: field for field, env in fields.items()}
    questions = [_param_question(params[name], card.env_id, message) for name, message in unclear.items()]
    questions += [
        _param_question(
            params[name], card.env_id, words=mission_words(field_of.get(name, name), by_field, query.scenario)
        )
        for name in missing
        if name not in taken
    ]
    given.update(_answer(questions, ask))
    _check_collectable(given, read)
    try:
        for name, value in given.items():
            if params[name].integer and float(value).is_integer():
                given[name] = int(value)
            elif not params[name].integer:
                given[name] = float(value)
            params[name].check(given[name])
        # The env sizes its spaces by the counts: refuse an absurd one before building it.
        check_counts(given, params)
        cards.instantiate(card, given).close()
    except ValueError as error:
        raise MissionError(f"{card.env_id} rejects the mission's parameters: {error}") from error
    session = Session(
        query=query,
        rewritten=rewritten,
        scenario=query.scenario,
        env_id=card.env_id,
        env_kwargs=given,
        rules=rules,
        max_rounds=max_rounds,
        ask=ask,
        paper_defaults={name: given[name] for name in taken},
    )
    session.record("receive", mission=query.mission)
    session.record("read", values=read, issues=[issue.field for issue in query.issues], notes=list(query.notes))
    session.record("rewrite", structured_query=query.to_dict(), rewritten_query=rewritten)
    session.record(
        "clarify",
        scenario_card=[doc_id for doc_id, rule in rules if rule is scenario],
        critical=list(scenario["critical"]),
        missing=missing,
        paper_defaults=dict(session.paper_defaults),
        env_kwargs=dict(given),
    )
    return session


def build_tools(session: Session, kb: KnowledgeBase) -> list[Tool]:
    """The agent's four tools, bound to this run's session and knowledge base."""

    def search_knowledge(query: str, library: str = "knowledge", top_k: int = 5) -> str:
        documents = kb.search(query, library=library, top_k=int(top_k))
        session.add_search(query, library, documents)
        return json.dumps([{"id": d.id, "content": d.content} for d in documents])

    def list_tools() -> str:
        session.tools_listed = True
        texts = [card.text() for card in cards.env_cards()]
        session.record("list_tools", env_ids=[card.env_id for card in cards.env_cards()])
        return "\n\n".join(texts)

    def ask_user(question: str, parameter: str = "") -> str:
        name = parameter or "question"
        if session.ask is None:
            session.record("ask_user", question=question, answer=None)
            return "No user is available (non-interactive run): use the documented defaults."
        answer = session.ask([Question(name, question, str)])[name]
        session.record("ask_user", question=question, answer=answer)
        return str(answer)

    def submit_spec(spec: dict[str, Any]) -> dict[str, Any]:
        if session.budget_spent():
            # The round budget holds whatever the generator does (an LLM may keep submitting, or submit several
            # specs in one reply): past it nothing is verified or accepted, and the generator is told to stop.
            session.record("submit_refused", reason=f"round budget of {session.max_rounds} spent")
            raise ValueError(f"no more submissions: the round budget of {session.max_rounds} is spent; stop")
        parsed, findings = verify_spec(spec, session.rules)
        blocking = [finding for finding in findings if finding.blocking]
        session.add_submission(findings, parsed if not blocking else None)
        if blocking:
            # An error keeps the agent running and shows the generator what to fix (Haystack: errored exit tools
            # do not exit).
            raise ValueError("spec rejected by self-verification: " + json.dumps([f.to_dict() for f in blocking]))
        return {"spec": parsed.model_dump(mode="json")}

    string = {"type": "string"}
    return [
        Tool(
            name="search_knowledge",
            description="Hybrid search of the UAV knowledge base. library: knowledge (system models, rules), tools "
            "(environment cards), algorithms (trainers and solvers).",
            parameters={
                "type": "object",
                "properties": {
                    "query": string,
                    "library": {"type": "string", "enum": list(LIBRARIES)},
                    "top_k": {"type": "integer", "minimum": 1, "maximum": 20},
                },
                "required": ["query"],
            },
            function=search_knowledge,
        ),
        Tool(
            name="list_tools",
            description="List the environment tool cards: parameters, ranges, spaces.",
            parameters={"type": "object", "properties": {}},
            function=list_tools,
        ),
        Tool(
            name="ask_user",
            description="Ask the user for a missing value.",
            parameters={
                "type": "object",
                "properties": {"question": string, "parameter": string},
                "required": ["question"],
            },
            function=ask_user,
        ),
        Tool(
            name="submit_spec",
            description="Submit the design spec (JSON object); it is verified before acceptance.",
            parameters={"type": "object", "properties": {"spec": {"type": "object"}}, "required": ["spec"]},
            function=submit_spec,
            outputs_to_state={"spec": {"source": "spec"}},
        ),
    ]


def _user_message(session: Session) -> str:
    return (
        f"Mission: {session.query.mission}\nRewritten query: {session.rewritten}\nScenario: {session.scenario}; "
        f"environment: {session.env_id}\nParameters already fixed (env_kwargs): {json.dumps(session.env_kwargs)}\n"
        f"Structured query: {json.dumps(session.query.to_dict())}"
    )


def plan_mission(
    mission: str,
    kb: KnowledgeBase,
    *,
    overrides: Mapping[str, Any] | None = None,
    ask: AskFn | None = None,
    llm: LLMConfig | None = None,
    max_rounds: int = 3,
    paper_defaults: bool = False,
) -> PlanResult:
    """Run Algorithm 1 on ``mission`` and return the accepted spec with its trace.

    :param paper_defaults: take the paper's value for each critical parameter the mission does not state
        (:func:`clarify`); the spec's ``paper_defaults`` and the trace list them.

    :raises MissionError: bad mission or parameter (:class:`MissingParameters` when values are missing and ``ask``
        is ``None``).
    :raises PlanningError: when no spec passes self-verification within ``max_rounds``.
    """
    session = clarify(mission, kb, overrides=overrides, ask=ask, max_rounds=max_rounds, paper_defaults=paper_defaults)
    schema = json.dumps(TaskSpec.model_json_schema(), separators=(",", ":"))
    agent = Agent(
        chat_generator=build_chat_generator(session, llm),
        tools=build_tools(session, kb),
        system_prompt=SYSTEM_PROMPT.format(schema=schema),
        exit_conditions=["submit_spec"],
        state_schema={"spec": {"type": dict}},
        max_agent_steps=MAX_AGENT_STEPS,
    )
    result = agent.run(messages=[ChatMessage.from_user(_user_message(session))])
    session.record("exit", exit_reason=result.get("exit_reason"), agent_steps=result.get("step_count"))
    if session.accepted is None:
        last = (
            [finding.message for finding in session.submissions[-1]] if session.submissions else ["no spec submitted"]
        )
        raise PlanningError(f"no spec passed self-verification in {len(session.submissions)} round(s): {last}")
    # what clarification took, not what a generator may have written into the field
    spec = session.accepted.model_copy(update={"paper_defaults": dict(session.paper_defaults)})
    return PlanResult(spec=spec, trace=session.summary())
