"""Scoring the mission reader against a labelled set of missions (``tests/data/missions.json``).

Each case is ``{"mission": text, "expect": {slot: value}}``. A slot is ``scenario``, ``objective``, a canonical
field of :data:`armait_rag.mission.FIELDS`, or a pair written as one slot: ``area`` ``[width, height]`` (metres),
``data_mb``, ``task_kb``, ``cycles`` ``[low, high]``. The value ``"?"`` means the reader must ask (raise an
:class:`armait_rag.mission.Issue`); a slot left out means the text does not state it and the reader must state nothing.

Outcomes per slot: *right* (the expected value, or a question where one is expected); *wrong* (a value stated with
confidence that is not the expected one: the failure that must never happen); *asked* (a question where a value was
expected, or where nothing was stated); *missed* (nothing where a value was expected).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from armait_rag.mission import FIELDS, Embedder, StructuredQuery, parse_mission

ASK = "?"
PAIRS = {
    "area": ("area_width_m", "area_height_m"),
    "data_mb": ("data_mb_low", "data_mb_high"),
    "task_kb": ("task_kb_low", "task_kb_high"),
    "cycles": ("cycles_low", "cycles_high"),
}
#: The slots scored, in table order.
SLOTS = (
    "scenario",
    "objective",
    "n_uavs",
    "n_nodes",
    "area",
    *(
        name
        for name in FIELDS
        if name not in {"n_uavs", "n_nodes", "area_m", *(n for pair in PAIRS.values() for n in pair)}
    ),
    "data_mb",
    "task_kb",
    "cycles",
)
DEFAULT_SET = Path(__file__).resolve().parent.parent / "tests" / "data" / "missions.json"


@dataclass
class SlotScore:
    """Counts of one slot over the set (see the module docstring for the outcomes)."""

    right: int = 0
    wrong: int = 0
    asked: int = 0
    missed: int = 0
    wrong_cases: list[str] = field(default_factory=list)

    @property
    def total(self) -> int:
        return self.right + self.wrong + self.asked + self.missed


def read_slots(query: StructuredQuery) -> dict[str, Any]:
    """What the reader says per slot: a value, :data:`ASK`, or nothing (slot absent)."""
    issues = {issue.field for issue in query.issues}
    said: dict[str, Any] = {}
    for slot in SLOTS:
        names = PAIRS.get(slot, (slot,))
        if slot in ("scenario", "objective"):
            value = getattr(query, slot)
            if value is not None:
                said[slot] = value
            elif slot in issues or slot == "scenario" or slot == "objective":
                said[slot] = ASK  # an unknown scenario or objective is always asked
        elif any(name in issues for name in names):
            said[slot] = ASK
        elif all(name in query.values for name in names):
            values = [query.values[name] for name in names]
            said[slot] = values if slot in PAIRS else values[0]
    return said


def _same(expected: Any, stated: Any) -> bool:
    if isinstance(expected, list) and isinstance(stated, list):
        return len(expected) == len(stated) and all(_same(a, b) for a, b in zip(expected, stated, strict=True))
    if isinstance(expected, (int, float)) and isinstance(stated, (int, float)):
        return math.isclose(float(expected), float(stated), rel_tol=1e-6)
    return expected == stated


def score(cases: Iterable[Mapping[str, Any]], embedder: Embedder | None | bool = True) -> dict[str, SlotScore]:
    """Per-slot outcomes of the reader over ``cases``."""
    scores = {slot: SlotScore() for slot in SLOTS}
    for case in cases:
        said = read_slots(parse_mission(case["mission"], embedder=embedder))
        expect = case["expect"]
        for slot in SLOTS:
            if slot not in expect and slot not in said:
                continue
            wanted, got = expect.get(slot), said.get(slot)
            entry = scores[slot]
            if (wanted == ASK and got == ASK) or (wanted not in (None, ASK) and _same(wanted, got)):
                entry.right += 1
            elif got not in (None, ASK):
                entry.wrong += 1
                entry.wrong_cases.append(f"{case['mission'][:70]!r}: expected {wanted!r}, read {got!r}")
            elif got == ASK:
                entry.asked += 1
            else:
                entry.missed += 1
    return scores


def load_cases(path: str | Path = DEFAULT_SET) -> list[dict[str, Any]]:
    """The labelled missions of ``path``."""
    return json.loads(Path(path).read_text(encoding="utf-8"))


def table(scores: Mapping[str, SlotScore]) -> str:
    """A Markdown table of per-slot accuracy, with the total."""
    lines = [
        "| slot | cases | right | asked | missed | wrong (stated with confidence) | accuracy |",
        "|---|---|---|---|---|---|---|",
    ]
    for slot, entry in scores.items():
        if entry.total:
            lines.append(
                f"| {slot} | {entry.total} | {entry.right} | {entry.asked} | {entry.missed} | {entry.wrong} | "
                f"{100 * entry.right / entry.total:.1f} % |"
            )
    right, total = sum(e.right for e in scores.values()), sum(e.total for e in scores.values())
    wrong = sum(e.wrong for e in scores.values())
    lines.append(
        f"| **all** | {total} | {right} | {sum(e.asked for e in scores.values())} | "
        f"{sum(e.missed for e in scores.values())} | {wrong} | {100 * right / total:.1f} % |"
    )
    return "\n".join(lines)
