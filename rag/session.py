"""The working memory of one planning run, shared by the agent's tools, its generators and the trace.

Every tool call, generator step, rewritten query, retrieval and verification is appended to :attr:`Session.trace`,
which ``trace.json`` holds verbatim.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from armait_rag.mission import StructuredQuery
from armait_rag.offline import quiet_haystack
from armait_rag.redact import redact_data
from armait_rag.spec import Finding, TaskSpec

quiet_haystack()  # before Haystack's first import, which reads the telemetry switch

from haystack import Document  # noqa: E402

#: A user prompt: receives the questions, returns one raw answer string per question name.
AskFn = Callable[[list["Question"]], dict[str, str]]


@dataclass(frozen=True)
class Question:
    """One clarification question.

    :param name: the env parameter (or ``scenario`` / ``objective``) it fills.
    :param prompt: the text shown to the user.
    :param parse: turns the raw answer into the value, raising ``ValueError`` (naming the field) when invalid.
    :param default: the paper's value of a parameter the mission does not state (what ``--paper-defaults`` takes);
        ``None`` for a value the mission states unclearly, and for a choice.
    :param words: words that state ``default`` in a mission ("150 MB storage"), or ``""`` when there are none.
    """

    name: str
    prompt: str
    parse: Callable[[str], Any]
    default: Any = None
    words: str = ""


@dataclass
class Search:
    """One retrieval: the round, the query, the library and the ids it returned."""

    round: int
    query: str
    library: str
    ids: list[str]


@dataclass
class Session:
    """State of one run of Algorithm 1.

    :param query: the parsed mission.
    :param rewritten: the rewritten query of round 1.
    :param scenario: the resolved scenario.
    :param env_id: the env the scenario card names.
    :param env_kwargs: mission-stated and clarified env parameters (already range-checked).
    :param rules: every rule of the knowledge base, for verification (read from the store, not retrieved).
    :param max_rounds: the most rounds of rewrite, retrieve, generate and verify.
    :param ask: the user prompt, or ``None`` when non-interactive.
    :param paper_defaults: the env parameters the mission does not state that were given the paper's values
        (``--paper-defaults``), with those values.
    """

    query: StructuredQuery
    rewritten: str
    scenario: str
    env_id: str
    env_kwargs: dict[str, int | float]
    rules: list[tuple[str, dict[str, Any]]]
    max_rounds: int = 3
    ask: AskFn | None = None
    paper_defaults: dict[str, int | float] = field(default_factory=dict)
    round: int = 1
    queries: list[str] = field(default_factory=list)
    searches: list[Search] = field(default_factory=list)
    evidence: dict[str, Document] = field(default_factory=dict)
    tools_listed: bool = False
    submissions: list[list[Finding]] = field(default_factory=list)
    accepted: TaskSpec | None = None
    trace: list[dict[str, Any]] = field(default_factory=list)

    def budget_spent(self) -> bool:
        """Whether the run is over: a spec was accepted or ``max_rounds`` submissions were made."""
        return self.accepted is not None or len(self.submissions) >= self.max_rounds

    def record(self, step: str, **details: Any) -> None:
        """Append one step to the trace, stamped with the current round; a registered secret or a URL's password in
        it is masked (:func:`armait_rag.redact.redact_data`), since the trace is written to ``trace.json`` and the
        report."""
        self.trace.append({"step": step, "round": self.round, **redact_data(details)})

    def add_search(self, query: str, library: str, documents: list[Document]) -> None:
        ids = [document.id for document in documents]
        self.searches.append(Search(self.round, query, library, ids))
        for document in documents:
            self.evidence.setdefault(document.id, document)
        self.record("retrieve", query=query, library=library, ids=ids)

    def searched(self, query: str, library: str) -> bool:
        """Whether this round already ran this search."""
        return any(s.round == self.round and s.query == query and s.library == library for s in self.searches)

    def add_submission(self, findings: list[Finding], accepted: TaskSpec | None) -> None:
        self.submissions.append(findings)
        self.record("verify", ok=accepted is not None, findings=[finding.to_dict() for finding in findings])
        if accepted is not None:
            self.accepted = accepted
        else:
            self.round += 1

    def summary(self) -> dict[str, Any]:
        """The trace with its roll-up: rounds, rewritten queries, retrieved ids and findings, what ``trace.json`` holds,
        with every registered secret and URL password masked (:func:`armait_rag.redact.redact_data`)."""
        return redact_data(
            {
                "mission": self.query.mission,
                "structured_query": self.query.to_dict(),
                "scenario": self.scenario,
                "env_id": self.env_id,
                "paper_defaults": dict(self.paper_defaults),
                "rounds": len(self.submissions),
                "accepted": self.accepted is not None,
                "rewritten_queries": self.queries,
                "retrieved_ids": [
                    {"round": s.round, "library": s.library, "query": s.query, "ids": s.ids} for s in self.searches
                ],
                "findings": [[finding.to_dict() for finding in findings] for findings in self.submissions],
                "steps": self.trace,
            }
        )
