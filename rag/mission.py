"""Mission intake (Algorithm 1, lines 1-2): validate the plain-language mission, parse it into a structured query and
rewrite it in the paper's query form.

The parser is a set of unit-aware regular expressions over the mission text; it extracts what the text states and
leaves the rest as missing, so the clarification step can ask for it. Quantities are normalised to the canonical
fields below (SI-ish units the envs use); the scenario card of the knowledge base maps them to env parameters.
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass, field
from typing import Any

#: Longest mission accepted: a few paragraphs. Longer input is refused rather than truncated.
MAX_MISSION_CHARS = 4000
#: Canonical fields the parser can fill, with their unit (the scenario cards map them onto env parameters).
FIELDS = {
    "n_uavs": "",
    "n_nodes": "",
    "area_m": "m",
    "area_width_m": "m",
    "area_height_m": "m",
    "storage_mb": "MB",
    "battery_mah": "mAh",
    "battery_v": "V",
    "uav_energy_j": "J",
    "speed_mps": "m/s",
    "height_m": "m",
    "n_slots": "",
    "data_mb_low": "MB",
    "data_mb_high": "MB",
    "task_kb_low": "KB",
    "task_kb_high": "KB",
    "cycles_low": "cycles",
    "cycles_high": "cycles",
    "max_distance_m": "m",
    "max_tasks_per_uav": "",
}
INTEGER_FIELDS = frozenset({"n_uavs", "n_nodes", "n_slots", "max_tasks_per_uav"})
SCENARIOS = ("data_collection", "mec")
OBJECTIVE_PHRASES = {
    "energy": "minimizing energy consumption",
    "latency": "minimizing task completion time",
    "throughput": "maximizing throughput and coverage",
}

_WORD_NUMBERS = {
    "one": 1,
    "two": 2,
    "three": 3,
    "four": 4,
    "five": 5,
    "six": 6,
    "seven": 7,
    "eight": 8,
    "nine": 9,
    "ten": 10,
    "eleven": 11,
    "twelve": 12,
    "thirteen": 13,
    "fourteen": 14,
    "fifteen": 15,
    "sixteen": 16,
    "seventeen": 17,
    "eighteen": 18,
    "nineteen": 19,
    "twenty": 20,
}
_SCI = r"\d+(?:\.\d+)?\s*(?:x|×|\*|\\times)\s*10\s*\^\s*\{?-?\d+\}?"
NUM = rf"(?:{_SCI}|\d{{1,3}}(?:,\d{{3}})+|\d+(?:\.\d+)?(?:[eE][-+]?\d+)?|{'|'.join(_WORD_NUMBERS)})"
_LENGTH_UNIT = r"(?:km|kilomet(?:er|re)s?|m|met(?:er|re)s?)"
_UAV = r"(?:uavs?|drones?|unmanned\s+aerial\s+vehicles?|quadrotors?|quadcopters?)"
_ADJ = r"(?:[a-z][a-z-]*\s+){0,2}?"
_IOT = r"(?:iot\s*devices?|iotds?|iot\s+nodes?|sensor\s+nodes?|sensors?|ground\s+devices?|devices?)"
_UE = r"(?:ues?|user\s+equipments?|mobile\s+users?|ground\s+users?|users?)"

_SCENARIO_CUES = {
    "data_collection": r"\b(?:collect(?:s|ing)?\s+data|data\s+collection|iot|iotds?|wireless\s+power|wpt|sensors?)\b",
    "mec": r"\b(?:edge\s+computing|mec|offload\w*|user\s+equipments?|ues?|cpu\s+cycles|computation(?:al)?\s+tasks?)\b",
}
_OBJECTIVE_CUES = {
    "energy": r"\b(?:energy|power\s+consumption)\b",
    "latency": r"\b(?:latency|delay|completion\s+time|makespan)\b",
    "throughput": r"\b(?:throughput|coverage\s+maximi[sz]\w*|maximi[sz]\w*\s+coverage)\b",
}
_CONSTRAINT_CUES = {
    "battery": r"\bbatter(?:y|ies)\b|\benergy\s+capacity\b",
    "storage": r"\bstorage\b|\bpayload\b|\bbuffer\b",
    "coverage": r"\bcoverage\b",
    "deadline": r"\bdeadline\b|\bquality[\s-]of[\s-]service\b|\bqos\b",
    "flight_range": r"\bflight\s+(?:range|distance)\b|\bmaxim(?:al|um)\s+distance\b",
    "collision": r"\bcollisions?\b",
}


class MissionError(ValueError):
    """The mission text cannot be planned from (empty, too long, not text, not a UAV mission, unsupported)."""


@dataclass
class StructuredQuery:
    """The structured form of a mission (the "rewritten query" of Algorithm 1).

    :param mission: the mission text as given.
    :param scenario: ``"data_collection"``, ``"mec"`` or ``None`` when the text does not say.
    :param objective: ``"energy"``, ``"latency"``, ``"throughput"`` or ``None``.
    :param values: canonical field -> number (see :data:`FIELDS`).
    :param constraints: constraint topics the text mentions (battery, storage, coverage, ...).
    :param action_hint: ``"discrete"`` / ``"continuous"`` when the text asks for one.
    :param notes: what the parser had to interpret (non-square area, unit conversions).
    """

    mission: str
    scenario: str | None = None
    objective: str | None = None
    values: dict[str, int | float] = field(default_factory=dict)
    constraints: list[str] = field(default_factory=list)
    action_hint: str | None = None
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def to_number(text: str) -> float:
    """A number as written in a mission: ``"1,000"``, ``"2 × 10^9"``, ``"1e6"``, ``"four"``."""
    text = text.strip().lower()
    if text in _WORD_NUMBERS:
        return float(_WORD_NUMBERS[text])
    sci = re.fullmatch(r"(\d+(?:\.\d+)?)\s*(?:x|×|\*|\\times)\s*10\s*\^\s*\{?(-?\d+)\}?", text)
    if sci:
        return float(sci.group(1)) * 10.0 ** int(sci.group(2))
    return float(text.replace(",", ""))


def validate_mission(text: Any) -> str:
    """Return the stripped mission or raise :class:`MissionError` saying what is wrong with it."""
    if not isinstance(text, str):
        raise MissionError(f"mission must be a string, got {type(text).__name__}")
    text = text.strip()
    if not text:
        raise MissionError(
            "mission is empty: describe the UAV task, e.g. 'dispatch 4 UAVs to collect data from "
            "500 IoT devices in a 1000 x 1000 m area, minimising energy'"
        )
    if len(text) > MAX_MISSION_CHARS:
        raise MissionError(f"mission is {len(text)} characters long; at most {MAX_MISSION_CHARS} are accepted")
    if re.search(r"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f]", text):
        raise MissionError("mission contains control characters; give plain text")
    visible = [char for char in text if not char.isspace()]
    letters = sum(char.isalpha() for char in visible)
    words = re.findall(r"[A-Za-z]{2,}", text)
    if letters < 0.5 * len(visible) or len(words) < 3:
        raise MissionError(f"mission does not read as a task description: {text[:80]!r}")
    if not re.search(rf"\b{_UAV}\b", text, re.IGNORECASE):
        raise MissionError(f"mission does not mention UAVs or drones: {text[:80]!r}")
    return text


def _first(pattern: str, text: str) -> re.Match[str] | None:
    return re.search(pattern, text, re.IGNORECASE)


def _length_m(value: str, unit: str | None) -> float:
    number = to_number(value)
    return number * 1000.0 if unit and unit.lower().startswith("k") else number


def _parse_area(text: str, query: StructuredQuery) -> None:
    match = _first(rf"({NUM})\s*({_LENGTH_UNIT})?\s*(?:x|×|\*|by)\s*({NUM})\s*({_LENGTH_UNIT})\b", text)
    if match:
        unit_b = match.group(4)
        width = _length_m(match.group(1), match.group(2) or unit_b)
        height = _length_m(match.group(3), unit_b)
    else:
        match = _first(rf"({NUM})\s*(?:km2|km²|square\s+kilomet(?:er|re)s?)", text)
        if not match:
            return
        width = height = math.sqrt(to_number(match.group(1))) * 1000.0
    query.values.update(area_width_m=width, area_height_m=height, area_m=max(width, height))
    if width != height:
        query.notes.append(
            f"area is {width:g} x {height:g} m; a square-area env uses the larger side {max(width, height):g} m"
        )


def _parse_quantities(text: str, query: StructuredQuery) -> None:
    patterns: list[tuple[str, str, float]] = [
        ("n_uavs", rf"({NUM})\s+{_ADJ}{_UAV}\b", 1.0),
        ("battery_mah", rf"({NUM})\s*mah\b", 1.0),
        ("battery_v", rf"({NUM})\s*(?:v|volts?)\b", 1.0),
        ("speed_mps", rf"({NUM})\s*(?:m/s|met(?:er|re)s?\s+per\s+second)", 1.0),
        ("speed_mps", rf"({NUM})\s*km/h\b", 1.0 / 3.6),
        ("n_slots", rf"({NUM})\s+(?:time[\s-]+)?slots?\b", 1.0),
        ("height_m", rf"(?:altitude|height)(?:\s+of)?[^.\d]{{0,20}}?({NUM})\s*(?:m|met(?:er|re)s?)\b", 1.0),
        ("height_m", rf"({NUM})\s*(?:m|met(?:er|re)s?)\s+(?:altitude|height|high)\b", 1.0),
        ("storage_mb", rf"(?:storage|memory|buffer|payload)[^.\d]{{0,30}}?({NUM})\s*(?:mb|megabytes?)\b", 1.0),
        ("storage_mb", rf"(?:storage|memory|buffer|payload)[^.\d]{{0,30}}?({NUM})\s*(?:gb|gigabytes?)\b", 1024.0),
        (
            "storage_mb",
            rf"({NUM})\s*(?:mb|megabytes?)\s+(?:of\s+)?(?:data\s+|on-board\s+)?(?:storage|memory|buffer)",
            1.0,
        ),
        (
            "storage_mb",
            rf"({NUM})\s*(?:gb|gigabytes?)\s+(?:of\s+)?(?:data\s+|on-board\s+)?(?:storage|memory|buffer)",
            1024.0,
        ),
        ("uav_energy_j", rf"(?:energy|battery)[^.\d]{{0,30}}?({NUM})\s*(?:j|joules?)\b", 1.0),
        ("uav_energy_j", rf"(?:energy|battery)[^.\d]{{0,30}}?({NUM})\s*kj\b", 1000.0),
        (
            "max_distance_m",
            rf"maxim(?:al|um)\s+(?:flight\s+)?distance[^.\d]{{0,20}}?({NUM})\s*(?:m|met(?:er|re)s?)\b",
            1.0,
        ),
        ("max_tasks_per_uav", rf"(?:at\s+most|up\s+to|maxim(?:al|um)\s+of)\s+({NUM})\s+(?:offloaded\s+)?tasks\b", 1.0),
    ]
    for name, pattern, scale in patterns:
        match = _first(pattern, text)
        if match and name not in query.values:
            query.values[name] = to_number(match.group(1)) * scale
    ranges = [
        ("data_mb", rf"(?:between|from)\s+({NUM})\s*(?:mb)?\s*(?:and|to|-)\s*({NUM})\s*(?:mb|megabytes?)\b"),
        ("task_kb", rf"(?:between|from)\s+({NUM})\s*(?:kb)?\s*(?:and|to|-)\s*({NUM})\s*(?:kb|kilobytes?)\b"),
        ("cycles", rf"({NUM})\s*(?:cpu\s+)?(?:cycles\s+)?(?:and|to|-)\s*({NUM})\s*(?:cpu\s+)?cycles\b"),
    ]
    for name, pattern in ranges:
        match = _first(pattern, text)
        if match:
            low, high = sorted((to_number(match.group(1)), to_number(match.group(2))))
            query.values[f"{name}_low"], query.values[f"{name}_high"] = low, high


def _parse_nodes(text: str, query: StructuredQuery) -> None:
    iot = _first(rf"({NUM})\s+{_ADJ}{_IOT}\b", text)
    ue = _first(rf"({NUM})\s+{_ADJ}{_UE}\b", text)
    chosen = (ue or iot) if query.scenario == "mec" else (iot or ue)
    if chosen:
        query.values["n_nodes"] = to_number(chosen.group(1))


def parse_mission(text: str) -> StructuredQuery:
    """Validate and parse a mission into a :class:`StructuredQuery`.

    :raises MissionError: on an empty, overlong, non-text or non-UAV mission.
    """
    text = validate_mission(text)
    query = StructuredQuery(mission=text)
    scores = {name: len(re.findall(cue, text, re.IGNORECASE)) for name, cue in _SCENARIO_CUES.items()}
    best = max(scores.values())
    leaders = [name for name, score in scores.items() if score == best]
    query.scenario = leaders[0] if best > 0 and len(leaders) == 1 else None
    query.objective = next((name for name, cue in _OBJECTIVE_CUES.items() if _first(cue, text)), None)
    query.constraints = [name for name, cue in _CONSTRAINT_CUES.items() if _first(cue, text)]
    for hint in ("discrete", "continuous"):
        if _first(rf"\b{hint}\b", text):
            query.action_hint = hint
    _parse_area(text, query)
    _parse_quantities(text, query)
    _parse_nodes(text, query)
    for name, value in list(query.values.items()):
        if name in INTEGER_FIELDS and float(value).is_integer():
            query.values[name] = int(value)
    return query


def rewrite(query: StructuredQuery) -> str:
    """The paper's rewritten-query form (Sec. III-A, "Query Rewriting"), filled from the structured query."""
    values = query.values
    objective = OBJECTIVE_PHRASES.get(query.objective or "", "the stated objective")
    fleet = f"{values['n_uavs']} UAVs" if "n_uavs" in values else "multiple UAVs"
    nodes = values.get("n_nodes", "the")
    if query.scenario == "data_collection":
        task = f"for efficient data collection from {nodes} IoT devices"
    elif query.scenario == "mec":
        task = f"providing mobile edge computing with task offloading to {nodes} user equipments"
    else:
        task = f"serving {nodes} ground nodes"
    if "area_width_m" in values:
        area = f"a {values['area_width_m']:g} x {values['area_height_m']:g} m target area"
    else:
        area = "a target area"
    sentence = (
        f"Based on the criterion of {objective}, construct a multi-UAV trajectory planning model using "
        f"reinforcement learning to coordinate the flight paths of {fleet} {task} in {area}"
    )
    if "n_slots" in values:
        sentence += f" over {values['n_slots']} time slots"
    limits = [
        f"{label} of {values[name]:g} {FIELDS[name]}"
        for name, label in (
            ("storage_mb", "a storage capacity"),
            ("battery_mah", "a battery capacity"),
            ("uav_energy_j", "a UAV energy budget"),
        )
        if name in values
    ]
    if limits:
        sentence += ", subject to " + " and ".join(limits) + " per UAV"
    return sentence + "."
