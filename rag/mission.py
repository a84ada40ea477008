"""Mission intake (Algorithm 1, lines 1-2): validate the plain-language mission, parse it into a structured query and
rewrite it in the paper's query form.

The reader never guesses. It finds every number in the text (digits, ``1,000``, ``1.000.000``, ``2 × 10^9``,
``1e6``, ``10k``, number words such as "three" or "two hundred and fifty"), reads its unit (m, km, MB, GB, KB, mAh,
Ah, Wh, kWh, J, V, m/s, km/h, cycles, km²) or the thing it counts (drones, UAVs, quadcopters; sensors, IoT devices,
nodes; users, UEs; time slots), and assigns it to a canonical field from the words around it ("a 400 m square",
"2 km by 2 km", "each drone can carry 200 MB"). A count noun the word lists do not know ("120 smart meters") is
matched by meaning against each field's description with the shipped MiniLM sentence embedding, and used only when the
match is clear. A count written ``1.000`` is one thousand (a European thousands separator: nobody writes one drone as
``1.000``); any other quantity written so (``2.500 MB``, a last digit 0) could be either reading and is asked about.
A comma before other than three digits is a decimal comma (``150,5 MB`` is 150.5 MB, ``1.000,5`` is 1000.5); digits
grouped in threes by a space, a thin space (U+2009), a narrow no-break space (U+202F) or an apostrophe (``10 000``,
``2'550``) are one number; each such reading is a note. A data unit's case decides bytes from bits: ``Mb``, ``Mbit``,
``megabits`` are megabits (``150 Mb`` is 18.75 MB, noted), ``MB``, ``MiB`` and a lower-case ``mb`` megabytes.

A value the text states but that cannot be planned with is an :class:`Issue`, never rewritten: a negative, zero,
fractional or exponent-form count, a count given as a range ("between 3 and 5 UAVs"), a value above its bound
(:data:`armait_rag.spec.COUNT_BOUNDS`, :data:`armait_rag.spec.MISSION_BOUNDS`), a quantity stated twice with different
values, an area given as one length. The clarification step turns each issue into a question (or, non-interactive, an
exit-2 finding). A mission that contradicts itself (a device holding more data than a UAV can store) is refused. Every
value taken from the text is kept with the words it came from (:attr:`StructuredQuery.sources`), which the trace lists;
what the reader saw but did not use is a note (:attr:`StructuredQuery.notes`), which the commands print.
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from armait_rag.scenarios import mission_scenario, mission_scenarios
from armait_rag.spec import COUNT_BOUNDS, MISSION_BOUNDS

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
OBJECTIVE_PHRASES = {
    "energy": "minimizing energy consumption",
    "latency": "minimizing task completion time",
    "throughput": "maximizing throughput and coverage",
}
#: Fields that are filled together: a problem with one is a problem with all of them.
FIELD_GROUPS = (
    ("area_width_m", "area_height_m", "area_m"),
    ("data_mb_low", "data_mb_high"),
    ("task_kb_low", "task_kb_high"),
    ("cycles_low", "cycles_high"),
)

_UNITS = {
    "zero": 0,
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
}
_TENS = {
    "twenty": 20,
    "thirty": 30,
    "forty": 40,
    "fifty": 50,
    "sixty": 60,
    "seventy": 70,
    "eighty": 80,
    "ninety": 90,
}
_SCALES = {"hundred": 100, "thousand": 1000, "million": 10**6}
_NUMBER_WORD = r"(?:" + "|".join([*_UNITS, *_TENS, *_SCALES, "dozen"]) + r")"
_WORDS = (
    rf"\b(?:a\s+(?:hundred|thousand|dozen)|a\s+pair\s+of|a\s+single|single|{_NUMBER_WORD})"
    rf"(?:[\s-]+(?:and[\s-]+)?{_NUMBER_WORD}\b)*\b"
)
_SCI = r"\d+(?:\.\d+)?\s*(?:x|\*|\\times)\s*10\s*(?:\^|\*\*)\s*\{?[-+]?\d+\}?"
_POW = r"(?<![\d.])10\s*(?:\^|\*\*)\s*\{?[-+]?\d+\}?"
#: Characters that group the digits of a number in threes: a space, a thin space (U+2009), a narrow no-break space
#: (U+202F, the SI's separator) and an apostrophe (Swiss usage; the reader turns a right quote into one).
_GROUP_SEP = "[ '\u2009\u202f]"
#: The digits and the mark just before a three-digit group, where the mark is none the reader knows between digits
#: (a separator, a decimal point, a range, an operator, a unit's slash): that group is likely a number's last three
#: digits, not a number of its own.
_GLUED_GROUP = re.compile(r"(?<![\d.,])\d{1,3}(?P<mark>[^\w\s.,'+\-*/:=<>()\[\]%~^|&;!?\"])$")
#: What each way of writing a number is called in the note that says how it was read.
_SEPARATOR_NAMES = {" ": "a space", "'": "an apostrophe", "\u2009": "a thin space", "\u202f": "a narrow no-break space"}
_NUMBER = re.compile(
    rf"(?P<sign>(?<![\w.)])-(?=\d)|\bminus\s+|\bnegative\s+)?"
    # a number never starts inside another: "1,000,5" holds no 0.5
    rf"(?<!\d)(?<!\d[,.])(?:(?P<sci>{_SCI})|(?P<pow>{_POW})|(?P<e>\d+(?:\.\d+)?e[-+]?\d+)"
    rf"|(?P<comma>\d{{1,3}}(?:,\d{{3}})+(?:\.\d+)?(?!\d|,\d))"
    rf"|(?P<euro>[1-9]\d{{0,2}}(?:\.\d{{3}})+,\d+(?!\d|,\d))"
    rf"|(?P<dots>[1-9]\d{{0,2}}(?:\.\d{{3}})+(?!\d|[.,]\d))"
    rf"|(?P<spaced>[1-9]\d{{0,2}}(?:{_GROUP_SEP}\d{{3}})+(?!\d|{_GROUP_SEP}\d)(?:[.,]\d+(?!\d|[.,]\d))?)"
    rf"|(?P<dcomma>\d+,\d+(?!\d|,\d))"
    rf"|(?P<plain>\d+(?:\.\d+)?)(?P<k>k(?![a-z/²2]))?|(?P<words>{_WORDS}))",
)
#: Kept for callers that build patterns from it: a number as the reader accepts it.
NUM = rf"(?:{_SCI}|{_POW}|\d{{1,3}}(?:,\d{{3}})+|\d+(?:\.\d+)?(?:[eE][-+]?\d+)?|{_NUMBER_WORD})"

_LENGTH = re.compile(r"[\s-]*(km|kilomet(?:er|re)s?|m|met(?:er|re)s?)(?![a-z/²2^])")
_SPEED = re.compile(
    r"\s*(m/s|mps|met(?:er|re)s?\s*(?:per|/|a)\s*s(?:ec(?:ond)?)?\b|km/h|kmh|kph|km\s*(?:per|an|/)\s*hour"
    r"|kilomet(?:er|re)s?\s*(?:per|an|/)\s*hour)"
)
_SQUARE_AREA = re.compile(
    r"[\s-]*(km2|km\^2|sq\.?\s*km\b|square\s+kilomet(?:er|re)s?|m2|m\^2|sq\.?\s*m\b|square\s+met(?:er|re)s?)"
)
#: A data unit in bytes or bits: TB, GB, MB, KB and their binary (MiB) and bit (Mb, Mbit, megabits) forms.
_DATA_UNIT = r"[tgmk]i?b(?:its?)?|(?:tera|giga|mega|kilo)(?:bytes?|bits?)"
_DATA = re.compile(rf"[\s-]*({_DATA_UNIT})\b")
_CHARGE = re.compile(r"[\s-]*(mah|ma[\s·]h|milliamp(?:ere)?[\s-]?hours?|ah|amp(?:ere)?[\s-]?hours?)\b")
_ENERGY = re.compile(r"[\s-]*(kwh|wh|watt[\s-]?hours?|kj|kilojoules?|mj|megajoules?|j|joules?)\b")
_VOLT = re.compile(r"[\s-]*(v|volts?)\b")
_CYCLES = re.compile(r"[\s-]*(?:cpu\s+)?(gcycles|gigacycles|cycles)\b")
#: Bytes in a unit of each prefix (binary, as the envs' 1 GB = 1024 MB), and the name of its bit unit.
_DATA_BYTES = {"t": 1024.0**4, "g": 1024.0**3, "m": 1024.0**2, "k": 1024.0}
_BIT_NAMES = {"t": "terabits", "g": "gigabits", "m": "megabits", "k": "kilobits"}
_MB, _KB = 1024.0**2, 1024.0
_ENERGY_J = {"kwh": 3.6e6, "wh": 3600.0, "watt": 3600.0, "kj": 1e3, "kilojoule": 1e3, "mj": 1e6, "megajoule": 1e6}

_UAV = (
    r"(?:uavs?|drones?|quadcopters?|quadrotors?|multicopters?|multirotors?|copters?|rotorcraft|aircraft|"
    r"unmanned\s+aerial\s+vehicles?|aerial\s+vehicles?|aerial\s+robots?)"
)
_IOT = (
    r"(?:iot\s*devices?|iotds?|iot\s+nodes?|iot\s+sensors?|sensor\s+nodes?|sensors?|ground\s+sensors?|"
    r"wireless\s+sensors?)"
)
_UE = (
    r"(?:ues?|user\s+equipments?|mobile\s+users?|ground\s+users?|users?|mobile\s+devices?|user\s+devices?|"
    r"smartphones?|phones?|handsets?|subscribers?|mobile\s+terminals?)"
)
_NODE = r"(?:nodes?|devices?|ground\s+devices?|ground\s+nodes?|terminals?|ground\s+terminals?)"
_SLOT = r"(?:time[\s-]+slots?|timeslots?|slots?|time[\s-]*steps?|decision\s+steps?|decision\s+epochs?)"
#: Count nouns by kind, most specific first (a "mobile device" is a user, a "sensor node" an IoT device).
_COUNT_NOUNS = (("uav", _UAV), ("ue", _UE), ("iot", _IOT), ("node", _NODE), ("slot", _SLOT), ("task", r"tasks?"))
#: The field each kind of count fills (tasks only as a limit, see :meth:`_Reader.count_field`).
_COUNT_FIELDS = {"uav": "n_uavs", "ue": "n_nodes", "iot": "n_nodes", "node": "n_nodes", "slot": "n_slots"}
#: Words that may stand between a count and its noun ("4 identical rotary-wing UAVs", "500 randomly deployed ...").
_STOP = r"(?:of|to|in|with|and|or|for|from|at|on|by|per|each|the|a|an|is|are|that|which|over|under|within|than)"
_ADJ = rf"(?:(?!{_STOP}\b)[a-z][a-z-]*\s+){{0,3}}?"
#: Words after a count that never make it a planning quantity (units of time, percentages, ...).
_NOT_COUNTED = re.compile(
    r"(?:hours?|h|minutes?|min|seconds?|s|sec|ms|days?|weeks?|times|percent|%|rounds?|episodes?|layers?|heads?|"
    r"iterations?|runs?|trials?|seeds?|db|dbm|ghz|mhz|hz|w|kw|watts?|degrees?|deg|x|by)\b"
)

_OBJECTIVE_TERMS = {
    "energy": r"energy|power\s+consumption|power\s+usage|power\s+use|battery\s+(?:use|usage|drain)|joules",
    "latency": r"latency|delay|completion\s+time|makespan|response\s+time|mission\s+time|flight\s+time|time",
    "throughput": r"throughput|coverage|data\s+rate|sum[\s-]+rate",
}
_MINIMISE = (
    r"\b(?:minimi[sz]\w*|reduc\w*|lower\w*|sav\w*|cut\w*|optimi[sz]\w*(?:\s+for)?|least|lowest|minimum|minimal|min|"
    r"conserv\w*|spend\w*\s+as\s+little|as\s+little|use\s+as\s+little|smallest)\b"
)
_MAXIMISE = r"\b(?:maximi[sz]\w*|increas\w*|boost\w*|highest|maximum|max|most)\b"
_OBJECTIVE_ADJECTIVES = {
    "energy": r"\benergy[\s-](?:efficien\w+|optimal|aware|saving|minimi[sz]\w*|frugal)\b|"
    r"\b(?:energy|power)(?:\s+(?:use|usage|consumption|draw|spent|bill))?\s+(?:as\s+low|to\s+a\s+minimum|minimal)\b|"
    r"\b(?:least|minimum|minimal|lowest|little)\s+(?:amount\s+of\s+|possible\s+)?(?:energy|power)\b",
    "latency": r"\b(?:low|minimum|minimal)[\s-]latency\b|\blatency[\s-](?:optimal|aware|minimi[sz]\w*)\b",
}
_CONSTRAINT_CUES = {
    "battery": r"\bbatter(?:y|ies)\b|\benergy\s+capacity\b",
    "storage": r"\bstorage\b|\bpayload\b|\bbuffer\b",
    "coverage": r"\bcoverage\b",
    "deadline": r"\bdeadline\b|\bquality[\s-]of[\s-]service\b|\bqos\b",
    "flight_range": r"\bflight\s+(?:range|distance)\b|\bmaxim(?:al|um)\s+distance\b",
    "collision": r"\bcollisions?\b",
}
_STORAGE_WORDS = re.compile(
    r"\b(?:storage|memory|buffer|capacity|carry|carries|carrying|hold|holds|holding|store|stores|storing|payload|"
    r"on-?board|disk|cache)\b"
)
_DEVICE_DATA_WORDS = re.compile(
    r"\b(?:each|every|per)\s+(?:iot\s*)?(?:device|sensor|node|iotd|ue|user|meter)s?\b|\bgenerat\w*|\bproduc\w*|"
    r"\bupload\w*|\bdata\s+(?:volume|size|amount)s?\b|\bcollected\s+by\s+each\b|\breadings?\b|\bamount\s+of\s+data\b|"
    r"\bdata\s+(?:each|apiece)\b"
)
_HEIGHT_BEFORE = re.compile(
    r"(?:altitude|height|elevation|fl(?:y|ies|ying|ight\s+level)\s+(?:at|@)|hover\w*\s+at|cruis\w*\s+at|"
    r"operat\w*\s+at|stay\w*\s+at|kept\s+at)\b[^.;,\d]{0,20}$"
)
_HEIGHT_AFTER = re.compile(r"^[\s-]*(?:altitude|height|high|above|agl|overhead|up\b|in\s+the\s+air)")
_SIDE_BEFORE = re.compile(
    r"(?:square|side|sides|side\s+length|edge)\s*(?:area\s+|region\s+|field\s+)?(?:of|with|is|:)?\s*"
    r"(?:side\s+)?(?:length\s+)?(?:of\s+)?$"
)
_SIDE_AFTER = re.compile(r"^[\s-]*(?:square|on\s+(?:a|each)\s+side|per\s+side|sides?\b|wide\b|edge)")
_AREA_WORDS = re.compile(r"\b(?:area|region|field|zone|district|terrain|site|campus|city|map)\b")
_DISTANCE_BEFORE = re.compile(
    r"(?:maxim(?:al|um)|max\.?|at\s+most|up\s+to|no\s+more\s+than|not\s+more\s+than|limit\s+of)"
    r"(?:\s+(?:flight|flying|travel|moving|movement))?(?:\s+(?:distance|move|moves|fly|flies|travel|travels|step))?"
    r"[^.;\d]{0,25}$"
)
_PER_SLOT = re.compile(
    r"\b(?:per|each|every|a|one|in\s+one|in\s+each|within\s+a|within\s+one)\s+(?:time\s+)?(?:slot|step)\b"
)
_TASKS_BEFORE = re.compile(
    r"(?:at\s+most|up\s+to|maxim(?:al|um)\s+of|max(?:imum)?|no\s+more\s+than|not\s+more\s+than|limit\s+of|cap\s+of)\s*$"
)
_CLAUSE_BREAK = re.compile(r"[.;!?](?=\s|$)|,\s|\n|\(|\)|\bwhile\b|\bwhereas\b")


class MissionError(ValueError):
    """The mission text cannot be planned from (empty, too long, not text, not a UAV mission, unsupported)."""


@dataclass
class Issue:
    """A value the mission states but that cannot be planned with as written; it becomes a question.

    :param field: the canonical field (or ``objective`` / ``scenario``).
    :param message: what is wrong, quoting the mission's words.
    :param words: the phrases of the mission it comes from.
    """

    field: str
    message: str
    words: list[str] = field(default_factory=list)


@dataclass
class StructuredQuery:
    """The structured form of a mission (the "rewritten query" of Algorithm 1).

    :param mission: the mission text as given.
    :param scenario: ``"data_collection"``, ``"mec"`` or ``None`` when the text does not say.
    :param objective: ``"energy"``, ``"latency"``, ``"throughput"`` or ``None``.
    :param values: canonical field -> number (see :data:`FIELDS`), only values stated clearly.
    :param constraints: constraint topics the text mentions (battery, storage, coverage, ...).
    :param action_hint: ``"discrete"`` / ``"continuous"`` when the text asks for one.
    :param notes: what the parser had to interpret (non-square area, unit conversions, numbers it did not use).
    :param sources: field (or ``scenario`` / ``objective``) -> the words of the mission it was read from.
    :param issues: stated values that cannot be used as written (conflicting, negative, absurd); each is asked.
    """

    mission: str
    scenario: str | None = None
    objective: str | None = None
    values: dict[str, int | float] = field(default_factory=dict)
    constraints: list[str] = field(default_factory=list)
    action_hint: str | None = None
    notes: list[str] = field(default_factory=list)
    sources: dict[str, str] = field(default_factory=dict)
    issues: list[Issue] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def issue_for(self, name: str) -> Issue | None:
        """The issue about canonical field ``name``, if any."""
        return next((issue for issue in self.issues if issue.field == name), None)


@dataclass(frozen=True)
class _Number:
    start: int
    end: int
    value: float
    text: str
    exponent: bool
    negative: bool
    words: bool
    #: ``1.000`` or ``2.500`` read with a thousands separator, where that reading is as likely as the decimal one in
    #: ``value`` (see :func:`_number_of`)
    thousands: float | None = None
    #: how a number written another way than plain digits was read ("a decimal comma", "digits grouped by a thin
    #: space"), for the note that says so
    reading: str | None = None


def _words_value(text: str) -> float:
    tokens = [token for token in re.split(r"[\s-]+", text) if token and token != "and"]
    if tokens[:2] == ["a", "pair"]:
        return 2.0
    if tokens[:2] == ["a", "single"] or tokens == ["single"]:
        return 1.0
    total, current = 0, 0
    for token in tokens:
        if token == "a":
            current = 1
        elif token in _UNITS:
            current += _UNITS[token]
        elif token in _TENS:
            current += _TENS[token]
        elif token == "dozen":
            current = (current or 1) * 12
        elif token == "hundred":
            current = (current or 1) * 100
        elif token in _SCALES:
            total += (current or 1) * _SCALES[token]
            current = 0
    return float(total + current)


def _plain(value: float) -> str:
    """``value`` in digits, never in exponent form (``:g`` writes 2550000.5 as 2.55e+06)."""
    return f"{value:.15g}" if abs(value) < 1e15 else f"{value:g}"


def _normalise(text: str) -> str:
    """``text`` with look-alike characters made one (a minus sign, a dash, a no-break space, a right quote used as
    an apostrophe), one character for one so that positions in it are positions in ``text``."""
    for before, after in (("×", "x"), ("−", "-"), ("–", "-"), ("—", "-"), ("²", "2"), ("\u00a0", " "), ("’", "'")):
        text = text.replace(before, after)
    # Other marks people (and word processors) put between groups of digits: a left quote, a modifier-letter
    # apostrophe, a prime, an acute accent, a figure space. Left as they were, "2‘000" read as a lone "000" ("is
    # zero") and "2′550 mAh" silently as 550 mAh.
    return re.sub(r"(?<=\d)[\u2018\u02bc\u2032\u00b4\u2007](?=\d{3}(?!\d))", _digit_group_mark, text)


def _digit_group_mark(match: re.Match[str]) -> str:
    """The separator a look-alike between digit groups stands for (one character, so positions stay)."""
    return " " if match.group() == "\u2007" else "'"


def to_number(text: str) -> float:
    """A number as written in a mission or an answer: ``"1,000"``, ``"150,5"`` (a decimal comma), ``"10 000"`` or
    ``"2'550"`` (digits grouped by a space, a thin space or an apostrophe), ``"2 × 10^9"``, ``"10^9"``, ``"1e6"``,
    ``"10k"``, ``"four"``, ``"two hundred"``, ``"-5"``.

    :raises ValueError: when ``text`` is not exactly one number.
    """
    cleaned = _normalise(text.strip()).lower()
    match = _NUMBER.fullmatch(cleaned)
    if not match:
        raise ValueError(f"not a number: {text!r}")
    return _number_of(match).value


def _number_of(match: re.Match[str]) -> _Number:
    groups = match.groupdict()
    exponent = False
    thousands = None
    reading = None
    if groups["sci"]:
        mantissa, power = re.fullmatch(
            r"(\d+(?:\.\d+)?)\s*(?:x|\*|\\times)\s*10\s*(?:\^|\*\*)\s*\{?([-+]?\d+)\}?", groups["sci"]
        ).groups()
        value, exponent = float(mantissa) * 10.0 ** int(power), True
    elif groups["pow"]:
        power = re.search(r"([-+]?\d+)\}?$", groups["pow"]).group(1)
        value, exponent = 10.0 ** int(power), True
    elif groups["e"]:
        value, exponent = float(groups["e"]), True
    elif groups["comma"]:
        value = float(groups["comma"].replace(",", ""))
    elif groups["euro"] or groups["dcomma"]:
        # "150,5 MB", "1.000,5 mAh": a comma before other than three digits is a decimal comma, never a separator
        # that cuts the number to its last digits
        written = groups["euro"] or groups["dcomma"]
        value, reading = float(written.replace(".", "").replace(",", ".")), "a decimal comma"
    elif groups["spaced"]:
        written = groups["spaced"]
        separator = next(char for char in written if not char.isdigit())
        value = float(re.sub(_GROUP_SEP, "", written).replace(",", "."))
        reading = f"digits grouped by {_SEPARATOR_NAMES[separator]}"
        if "," in written:
            reading += " and a decimal comma"
    elif groups["dots"]:
        grouped = float(groups["dots"].replace(".", ""))
        if groups["dots"].count(".") > 1:  # "1.000.000": only a thousands separator repeats
            value = grouped
        else:
            value = float(groups["dots"])
            # "1.000", "2.500": a decimal rarely ends in a zero, a European thousand always may; the reader decides
            # (a count) or asks. "28.305" stays a decimal (and a count so written is not whole: asked too).
            thousands = grouped if groups["dots"].endswith("0") else None
    elif groups["plain"]:
        value = float(groups["plain"]) * (1000.0 if groups["k"] else 1.0)
    else:
        value = _words_value(groups["words"])
    negative = bool(groups["sign"])
    return _Number(
        start=match.start(),
        end=match.end(),
        value=-value if negative else value,
        text=match.group(0),
        exponent=exponent,
        negative=negative,
        words=bool(groups["words"]),
        thousands=thousands,
        reading=reading,
    )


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
    undecodable = re.search(r"[\ud800-\udfff]", text)
    if undecodable:
        # Python keeps bytes that are not UTF-8 (a Latin-1 file, a binary one) as lone surrogates; they reached the
        # spec's schema, which refused every round, and writing the trace failed after
        char = ord(undecodable.group())
        byte = f"byte 0x{char - 0xDC00:02x}" if 0xDC80 <= char <= 0xDCFF else f"code point U+{char:04X}"
        raise MissionError(
            f"mission is not UTF-8 text: {byte} at character {undecodable.start() + 1} cannot be decoded; save the "
            "mission as UTF-8 (e.g. iconv -f latin1 -t utf-8) and run again"
        )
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


# ---------------------------------------------------------------------------------------------------- semantic match
#: Descriptions of what a count can refer to, for nouns the word lists do not know.
COUNT_KINDS: dict[str, tuple[str, ...]] = {
    "uav": ("drones", "unmanned aerial vehicles", "quadcopters", "flying robots"),
    "iot": ("IoT devices", "sensors", "sensor nodes", "smart meters", "environmental monitors"),
    "ue": ("user equipments", "mobile users", "smartphones", "mobile phones", "people with phones"),
    "slot": ("time slots", "time steps"),
    "other": ("buildings", "hours", "minutes", "kilograms", "depots", "charging stations", "obstacles", "antennas"),
}
#: A semantic match is used only above this cosine similarity and this margin over the runner-up.
SEMANTIC_MIN_SIMILARITY = 0.55
SEMANTIC_MIN_MARGIN = 0.08

#: Embeds texts as unit vectors; ``None`` disables the semantic match (rules only).
Embedder = Callable[[Sequence[str]], list[list[float]]]


@functools.lru_cache(maxsize=1)
def default_embedder() -> Embedder:
    """The knowledge base's offline MiniLM embedder (loaded once per process, shared with retrieval)."""
    from armait_rag.offline import quiet_haystack

    quiet_haystack()  # before Haystack's first import, which reads the telemetry switch
    from haystack import Document

    from armait_rag.knowledge_base import default_embedders

    embedder = default_embedders().document_embedder

    def embed(texts: Sequence[str]) -> list[list[float]]:
        documents = embedder.run(documents=[Document(content=text) for text in texts])["documents"]
        return [list(document.embedding) for document in documents]

    return embed


@functools.lru_cache(maxsize=256)
def _embed_cached(embedder: Embedder, text: str) -> tuple[float, ...]:
    return tuple(embedder([text])[0])


def _best_match(embedder: Embedder, text: str, labels: dict[str, tuple[str, ...]]) -> tuple[str | None, float]:
    """The label whose descriptions are most similar to ``text``, if the match is clear, with its similarity."""
    query = _embed_cached(embedder, text)
    scores = {}
    for label, descriptions in labels.items():
        scores[label] = max(
            sum(a * b for a, b in zip(query, _embed_cached(embedder, d), strict=True)) for d in descriptions
        )
    ranked = sorted(scores.items(), key=lambda item: item[1], reverse=True)
    (best, score), runner_up = ranked[0], ranked[1][1] if len(ranked) > 1 else -1.0
    if score >= SEMANTIC_MIN_SIMILARITY and score - runner_up >= SEMANTIC_MIN_MARGIN:
        return best, score
    return None, score


# ---------------------------------------------------------------------------------------------------- the reader
class _Reader:
    """One pass over one mission: numbers in, candidate values (with their words) per field out."""

    def __init__(self, text: str, embedder: Embedder | None) -> None:
        self.text = text
        self.low = _normalise(text).lower()
        if len(self.low) != len(text):  # a character whose lower case is longer: quote the lowered text
            self.text = self.low
        self.embedder = embedder
        self.numbers = [_number_of(match) for match in _NUMBER.finditer(self.low)]
        self.used: set[int] = set()
        self.candidates: dict[str, list[tuple[float, str, str | None]]] = {}
        self.node_kinds: list[str] = []
        self.notes: list[str] = []
        self.breaks = [match.start() for match in _CLAUSE_BREAK.finditer(self.low)]

    # -- helpers
    def words(self, start: int, end: int) -> str:
        return " ".join(self.text[start:end].split())

    def clause(self, start: int, end: int) -> tuple[int, int]:
        before = [b for b in self.breaks if b < start]
        after = [b for b in self.breaks if b >= end]
        return (before[-1] + 1 if before else 0), (after[0] if after else len(self.low))

    def head(self, number: _Number, chars: int = 60) -> str:
        clause_start, _ = self.clause(number.start, number.end)
        return self.low[max(clause_start, number.start - chars) : number.start]

    def put(self, name: str, value: float, words: str, problem: str | None = None) -> None:
        self.candidates.setdefault(name, []).append((value, words, problem))

    def problem_of(self, number: _Number, name: str, count: bool) -> str | None:
        """Why ``number`` cannot be used for ``name`` as written, or ``None``."""
        glued = _GLUED_GROUP.search(self.text[: number.start])
        if glued and re.fullmatch(r"\d{3}", number.text.strip()):
            # "2`000": the last group of a number whose separator the reader does not know; alone it read as
            # zero ("'000' is zero") or as the wrong number ("2`550 mAh" as 550)
            written = glued.group() + number.text.strip()
            digits = int(re.sub(r"\D", "", written))
            return (
                f"{written!r} groups its digits with {glued.group('mark')!r}, which the reader does not take as a "
                f"thousands separator: write {digits} (or {digits:,})"
            )
        if number.negative or number.value < 0:
            return f"{number.text.strip()!r} is negative"
        if number.value == 0 and not name.endswith("_low"):
            return f"{number.text.strip()!r} is zero"
        if count and number.exponent:
            return f"{number.text.strip()!r} is a count in exponent form"
        if count and not float(number.value).is_integer():
            return f"{number.text.strip()!r} is not a whole number"
        if number.thousands is not None:
            return (
                f"{number.text.strip()!r} could be {number.value:g} or {number.thousands:g} (a thousands separator): "
                f"write {number.value:g} or {number.thousands:g}"
            )
        return None

    def bound_problem(self, name: str, value: float) -> str | None:
        bound = COUNT_BOUNDS.get(name, MISSION_BOUNDS.get(name))
        if bound is not None and value > bound:
            return f"{value:g} {FIELDS.get(name, '')} is above the bound {bound:g}".replace("  ", " ")
        return None

    def add(self, name: str, number: _Number, value: float, words: str, count: bool = False) -> None:
        problem = self.problem_of(number, name, count) or self.bound_problem(name, value)
        self.put(name, value, words, problem)
        self.used.add(number.start)

    # -- passes
    def read(self) -> None:
        self.read_areas()
        self.read_ranges()
        for number in self.numbers:
            if number.start not in self.used:
                self.read_single(number)
        for number in self.numbers:
            if number.reading and number.start in self.used:  # said, so that a misreading is seen
                written = self.words(number.start, number.end)
                self.notes.append(f"{written!r} is read as {_plain(number.value)} ({number.reading})")

    def read_areas(self) -> None:
        for first, second in zip(self.numbers, self.numbers[1:], strict=False):
            if first.start in self.used or second.start in self.used:
                continue
            between = self.low[first.end : second.start]
            link = re.fullmatch(r"\s*(?:(km|kilomet(?:er|re)s?|m|met(?:er|re)s?)\s*)?(?:x|by|times|\*)\s*", between)
            if not link:
                continue
            unit_b = _LENGTH.match(self.low, second.end)
            if unit_b is None:
                if _SQUARE_AREA.match(self.low, second.end) or _DATA.match(self.low, second.end):
                    continue
                if re.match(r"\s*(?:\w+\s+){0,2}?(?:area|region|field|zone|grid)\b", self.low[second.end :]):
                    words = self.words(first.start, second.end)
                    for name in ("area_width_m", "area_height_m", "area_m"):
                        self.put(name, 0.0, words, f"{words!r} gives no unit (m or km)")
                    self.used.update((first.start, second.start))
                continue
            unit_a = link.group(1) or unit_b.group(1)
            width = first.value * (1000.0 if unit_a.startswith("k") else 1.0)
            height = second.value * (1000.0 if unit_b.group(1).startswith("k") else 1.0)
            words = self.words(first.start, unit_b.end())
            self.add_area(first, second, width, height, words)

    def add_area(self, first: _Number, second: _Number | None, width: float, height: float, words: str) -> None:
        problem = self.problem_of(first, "area_m", False) or (second and self.problem_of(second, "area_m", False))
        problem = problem or self.bound_problem("area_m", max(width, height))
        self.put("area_width_m", width, words, problem)
        self.put("area_height_m", height, words, problem)
        self.put("area_m", max(width, height), words, problem)
        self.used.add(first.start)
        if second is not None:
            self.used.add(second.start)

    def read_ranges(self) -> None:
        for first, second in zip(self.numbers, self.numbers[1:], strict=False):
            if first.start in self.used or second.start in self.used:
                continue
            between = self.low[first.end : second.start]
            link = re.fullmatch(
                rf"\s*(?:({_DATA_UNIT}|(?:cpu\s+)?cycles)\s*)?(?:and|to|-|through|or)\s*",
                between,
            )
            if not link:
                continue
            head = self.head(first, 30)
            if link.group(0).strip() == "and" and not re.search(r"\bbetween\s*$", head):
                continue
            if not link.group(1) and self.read_count_range(first, second, head):
                continue
            if link.group(0).strip() in ("or",):
                continue
            data, cycles = _DATA.match(self.low, second.end), _CYCLES.match(self.low, second.end)
            if data is None and cycles is None:
                continue
            end = (data or cycles).end()
            lead = re.search(r"(?:between|from)\s*$", head)
            words = self.words(first.start - (len(lead.group(0)) if lead else 0), end)
            low_value, high_value = sorted((first.value, second.value))
            if cycles is not None:
                scale = 1e9 if cycles.group(1).startswith("g") else 1.0
                names, bits = ("cycles_low", "cycles_high"), None
            else:
                size, bits = self.data_unit(data)
                if data.group(1).startswith("k"):
                    scale, names, unit = size / _KB, ("task_kb_low", "task_kb_high"), "KB"
                else:
                    scale, names, unit = size / _MB, ("data_mb_low", "data_mb_high"), "MB"
                    clause_start, clause_end = self.clause(first.start, end)
                    clause = self.low[clause_start:clause_end]
                    if _STORAGE_WORDS.search(clause) and not _DEVICE_DATA_WORDS.search(clause):
                        for name in ("storage_mb",):
                            self.put(name, 0.0, words, f"{words!r} gives the storage as a range")
                        self.used.update((first.start, second.start))
                        continue
            problem = None
            for number, name in ((first, names[0]), (second, names[1])):
                problem = problem or self.problem_of(number, name, False)
            low_value, high_value = low_value * scale, high_value * scale
            if bits:
                self.notes.append(
                    f"{words!r} is read as {bits}: {_plain(low_value)} to {_plain(high_value)} {unit} "
                    f"(write {unit} for {'kilo' if unit == 'KB' else 'mega'}bytes)"
                )
            problem = problem or self.bound_problem(names[1], high_value)
            self.put(names[0], low_value, words, problem)
            self.put(names[1], high_value, words, problem)
            self.used.update((first.start, second.start))

    def read_count_range(self, first: _Number, second: _Number, head: str) -> bool:
        """A count given as a range ("between 3 and 5 UAVs", "3-5 drones", "3 or 4 UAVs"): an issue of its field,
        never the upper end; return whether it was one."""
        kind, match = self.count_noun(second)
        name = None if kind is None else self.count_field(kind, second)
        if name is None or match is None:
            return False
        lead = re.search(r"(?:between|from)\s*$", head)
        words = self.words(first.start - (len(lead.group(0)) if lead else 0), second.end + match.end())
        self.put(name, 0.0, words, f"{words!r} gives a range: say how many")
        self.used.update((first.start, second.start))
        return True

    def read_single(self, number: _Number) -> None:
        at = number.end
        low = self.low
        if number.words and number.text.strip() == "one" and re.match(r"\s+of\b", low[at:]):
            return
        if match := _SPEED.match(low, at):
            unit = match.group(1)
            scale = 1.0 / 3.6 if "h" in unit and "k" in unit else 1.0
            self.add("speed_mps", number, number.value * scale, self.words(number.start, match.end()))
            return
        if match := _SQUARE_AREA.match(low, at):
            scale = 1e6 if "k" in match.group(1) else 1.0
            side = math.sqrt(max(number.value, 0.0) * scale)
            words = self.words(number.start, match.end())
            self.notes.append(f"area {words!r} is read as a square of side {side:g} m")
            self.add_area(number, None, side, side, words)
            return
        if match := _DATA.match(low, at):
            self.read_data(number, match)
            return
        if match := _CHARGE.match(low, at):
            scale = 1.0 if match.group(1).startswith("m") else 1000.0
            self.add("battery_mah", number, number.value * scale, self.words(number.start, match.end()))
            return
        if match := _ENERGY.match(low, at):
            unit = re.sub(r"s$", "", match.group(1).split()[0].split("-")[0])
            scale = _ENERGY_J.get(unit, 1.0)
            self.add("uav_energy_j", number, number.value * scale, self.words(number.start, match.end()))
            return
        if match := _VOLT.match(low, at):
            self.add("battery_v", number, number.value, self.words(number.start, match.end()))
            return
        if match := _LENGTH.match(low, at):
            self.read_length(number, match)
            return
        if _CYCLES.match(low, at):
            return
        self.read_count(number)

    def data_unit(self, match: re.Match[str]) -> tuple[float, str | None]:
        """Bytes in one unit of the data unit ``match`` found, and the unit's name when it counts bits.

        The case of the mission's own text decides: ``Mb``, ``Mbit``, ``megabits`` are megabits (an eighth of a
        megabyte), ``MB``, ``MiB``, ``megabytes`` and the all-lower-case ``mb`` (how people type megabytes) are
        megabytes.
        """
        written = self.text[match.start(1) : match.end(1)]
        low = written.lower()
        bits = "bit" in low or (low.endswith("b") and not written.islower() and not written.endswith("B"))
        size = _DATA_BYTES[low[0]]
        return (size / 8.0, _BIT_NAMES[low[0]]) if bits else (size, None)

    def read_data(self, number: _Number, match: re.Match[str]) -> None:
        words = self.words(number.start, match.end())
        clause_start, clause_end = self.clause(number.start, match.end())
        clause = self.low[clause_start:clause_end]
        if match.group(1).startswith("k"):
            self.notes.append(f"{words!r} is not used (a single task size; give a range 'between A and B KB')")
            return
        size, bits = self.data_unit(match)
        value = number.value * size / _MB
        device_data = _DEVICE_DATA_WORDS.search(clause)
        names = ("storage_mb",) if _STORAGE_WORDS.search(clause) and not device_data else ()
        if device_data:  # "each device holds 500 MB of data": every device holds that much, a range of one value
            names = ("data_mb_low", "data_mb_high")
        if names:
            if bits:
                self.notes.append(f"{words!r} is read as {bits}: {_plain(value)} MB (write MB for megabytes)")
            for name in names:
                self.add(name, number, value, words)
            return
        self.notes.append(f"{words!r} is not used: it does not say it is the UAV storage or the device data range")

    def read_length(self, number: _Number, match: re.Match[str]) -> None:
        scale = 1000.0 if match.group(1).startswith("k") else 1.0
        value = number.value * scale
        words = self.words(number.start, match.end())
        head, tail = self.head(number, 50), self.low[match.end() : match.end() + 40]
        clause_start, clause_end = self.clause(number.start, match.end())
        clause = self.low[clause_start:clause_end]
        if _DISTANCE_BEFORE.search(head) and (_PER_SLOT.search(clause) or "distance" in head):
            self.add("max_distance_m", number, value, words)
        elif _HEIGHT_BEFORE.search(head) or _HEIGHT_AFTER.match(tail):
            self.add("height_m", number, value, words)
        elif side := _SIDE_AFTER.match(tail):
            self.add_area(number, None, value, value, self.words(number.start, match.end() + side.end()))
        elif _SIDE_BEFORE.search(head):
            self.add_area(number, None, value, value, words)
        elif _AREA_WORDS.search(self.low[max(clause_start, number.start - 25) : match.end() + 15]):
            for name in ("area_width_m", "area_height_m", "area_m"):
                self.put(name, value, words, f"{words!r} gives one length: say the side or both sides of the area")
            self.used.add(number.start)
        else:
            self.notes.append(f"{words!r} is not used: it does not say what the length is")

    def count_noun(self, number: _Number) -> tuple[str | None, re.Match[str] | None]:
        """The kind of thing ``number`` counts by the word lists (:data:`_COUNT_NOUNS`) and the match of its noun."""
        rest = self.low[number.end :]
        return next(
            (
                (name, found)
                for name, noun in _COUNT_NOUNS
                if (found := re.match(rf"[\s-]*{_ADJ}({noun})\b", rest)) is not None
            ),
            (None, None),
        )

    def count_field(self, kind: str, number: _Number) -> str | None:
        """The field a count of ``kind`` fills (tasks only as a limit: "at most 5 tasks"), or ``None``."""
        if kind == "task":
            return "max_tasks_per_uav" if _TASKS_BEFORE.search(self.head(number, 30)) else None
        return _COUNT_FIELDS.get(kind)

    def read_count(self, number: _Number) -> None:
        rest = self.low[number.end :]
        if share := re.match(r"\s*(?:%|per\s*cent\b)", rest):
            # a share (a collection target, a battery level) sets no parameter of the envs: say so, never drop it
            words = self.words(number.start, number.end + share.end())
            self.notes.append(f"{words!r} is not used: no parameter of the planner takes a percentage")
            return
        if _NOT_COUNTED.match(rest.lstrip(" -")):
            return
        kind, match = self.count_noun(number)
        if match is None:
            kind, match = self.semantic_kind(number)
            if kind is None or match is None:
                return
        words = self.words(number.start, number.end + match.end())
        name = self.count_field(kind, number)
        if name is None:
            return
        if number.thousands is not None:  # "1.000 IoT devices": a count is never the decimal 1.000
            self.notes.append(f"{words!r} is read as {number.thousands:g} (a thousands separator)")
            number = replace(number, value=number.thousands, thousands=None)
        if name == "n_nodes":
            self.node_kinds.append(kind)
        self.add(name, number, number.value, words, count=True)

    def semantic_kind(self, number: _Number) -> tuple[str | None, re.Match[str] | None]:
        """The kind of an unknown count noun by meaning (``None`` without an embedder or a clear match)."""
        word = rf"(?!{_STOP}\b)[a-z][a-z-]*"
        match = re.match(rf"[\s-]*({word}(?:\s+{word}){{0,2}})", self.low[number.end :])
        if match is None or self.embedder is None:
            return None, None
        phrase = match.group(1)
        kind, score = _best_match(self.embedder, phrase, COUNT_KINDS)
        if kind is None or kind == "other":
            return None, None
        words = self.words(number.start, number.end + match.end())
        self.notes.append(f"{words!r} read as {kind} by meaning (similarity {score:.2f})")
        return kind, match


def _objectives(low: str) -> list[tuple[str, str]]:
    """Every ``(objective, words)`` the mission asks for: a minimise/maximise verb followed by its target."""
    found: list[tuple[str, str]] = []
    for verbs, targets in ((_MINIMISE, ("energy", "latency")), (_MAXIMISE, ("throughput",))):
        for verb in re.finditer(verbs, low):
            window = re.match(
                r"(?:[\s-]+(?:the|total|overall|sum|of|for|all|uav|uavs|ue|ues|drone|drones|fleet|"
                r"system|mission|average|mean|whole|possible|its|their|our|and|,|users?|devices?|sensors?|handsets?|nodes?|"
                r"[a-z]+'s?)(?![\w']))*[\s-]*",
                low[verb.end() :],
            )
            start = verb.end() + window.end()
            for name in targets:
                target = re.match(rf"(?:{_OBJECTIVE_TERMS[name]})\b", low[start:])
                if target:
                    found.append((name, low[verb.start() : start + target.end()]))
                    rest = low[start + target.end() : start + target.end() + 40]
                    for other, pattern in _OBJECTIVE_TERMS.items():
                        also = re.match(rf"\s*(?:,|and|&|as\s+well\s+as|plus)\s+(?:the\s+)?(?:{pattern})\b", rest)
                        if other != name and also:
                            found.append((other, low[verb.start() : start + target.end() + also.end()]))
    for name, pattern in _OBJECTIVE_ADJECTIVES.items():
        for match in re.finditer(pattern, low):
            found.append((name, match.group(0)))
    return found


def _scenario(low: str, node_kinds: list[str], embedder: Embedder | None) -> tuple[str | None, str]:
    cues = {item.name: [m.group(0) for m in re.finditer(item.cue, low)] for item in mission_scenarios()}
    scores = {name: len(found) for name, found in cues.items()}
    best = max(scores.values())
    leaders = [name for name, score in scores.items() if score == best]
    if best > 0 and len(leaders) == 1:
        return leaders[0], ", ".join(dict.fromkeys(cues[leaders[0]]))
    if best == 0 and embedder is not None:
        labels = {item.name: (item.description,) for item in mission_scenarios()}
        name, score = _best_match(embedder, low, labels)
        if name is not None:
            return name, f"by meaning ({score:.2f})"
    return None, ""


def parse_mission(text: str, embedder: Embedder | None | bool = True) -> StructuredQuery:
    """Validate and parse a mission into a :class:`StructuredQuery`.

    :param text: the mission.
    :param embedder: the sentence embedder for the semantic matches; ``True`` (default) loads the shipped MiniLM
        model on first need, ``None`` or ``False`` uses the rules only.
    :raises MissionError: on an empty, overlong, non-text or non-UAV mission.
    """
    text = validate_mission(text)
    if embedder is True:
        embedder = _LazyEmbedder()
    elif embedder is False:
        embedder = None
    query = StructuredQuery(mission=text)
    reader = _Reader(text, embedder)
    reader.read()
    query.notes.extend(reader.notes)
    _settle(reader, query)
    query.scenario, scenario_words = _scenario(reader.low, reader.node_kinds, embedder)
    if query.scenario:
        query.sources["scenario"] = scenario_words
    objectives = _objectives(reader.low)
    distinct = list(dict.fromkeys(name for name, _ in objectives))
    if len(distinct) == 1:
        query.objective = distinct[0]
        query.sources["objective"] = "; ".join(dict.fromkeys(words for _, words in objectives))
    elif distinct:
        query.issues.append(
            Issue(
                "objective",
                f"the mission asks for several objectives {distinct}: "
                + "; ".join(repr(words) for _, words in objectives),
                [words for _, words in objectives],
            )
        )
    query.constraints = [name for name, cue in _CONSTRAINT_CUES.items() if re.search(cue, reader.low)]
    for hint in ("discrete", "continuous"):
        if re.search(rf"\b{hint}\b", reader.low):
            query.action_hint = hint
    return query


def _settle(reader: _Reader, query: StructuredQuery) -> None:
    """Turn the candidates into values (with their words) or issues: conflicts and problems are never resolved."""
    problems: dict[str, Issue] = {}
    for name, candidates in reader.candidates.items():
        bad = [(words, problem) for _, words, problem in candidates if problem]
        values = list(dict.fromkeys(value for value, _, problem in candidates if not problem))
        if bad:
            problems[name] = Issue(name, "; ".join(problem for _, problem in bad), [words for words, _ in bad])
        elif len(values) > 1:
            stated = [f"{value:g} ({words!r})" for value, words, _ in candidates]
            problems[name] = Issue(
                name,
                f"the mission states {name} twice with different values: {' and '.join(dict.fromkeys(stated))}",
                list(dict.fromkeys(words for _, words, _ in candidates)),
            )
        else:
            value = values[0]
            query.values[name] = int(value) if name in INTEGER_FIELDS else value
            query.sources[name] = " + ".join(dict.fromkeys(words for _, words, _ in candidates))
    for group in FIELD_GROUPS:
        issue = next((problems[name] for name in group if name in problems), None)
        if issue is None:
            continue
        for name in group:
            query.values.pop(name, None)
            query.sources.pop(name, None)
            problems.setdefault(name, Issue(name, issue.message, issue.words))
    query.issues.extend(problems.values())
    width, height = query.values.get("area_width_m"), query.values.get("area_height_m")
    if width is not None and height is not None and width != height:
        query.notes.append(
            f"area is {width:g} x {height:g} m; a square-area env uses the larger side {max(width, height):g} m"
        )


class _LazyEmbedder:
    """Loads the shipped embedder only when a semantic match is needed (most missions need none)."""

    def __call__(self, texts: Sequence[str]) -> list[list[float]]:
        return default_embedder()(texts)

    def __hash__(self) -> int:
        return hash(_LazyEmbedder)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _LazyEmbedder)


#: How a mission states a canonical field, for the words a refusal offers to add to it; ``{nodes}`` is the scenario's
#: noun for its nodes. The reader reads each back as the same value (tests/test_rag_reader.py).
_PHRASES = {
    "n_uavs": "{value} UAVs",
    "n_nodes": "{value} {nodes}",
    "area_m": "{value} x {value} m area",
    "area_width_m": "{value} x {other} m area",
    "area_height_m": "{other} x {value} m area",
    "storage_mb": "{value} MB storage",
    "battery_mah": "{value} mAh battery",
    "battery_v": "{value} V battery",
    "speed_mps": "flying at {value} m/s",
    "height_m": "flying at an altitude of {value} m",
    "n_slots": "{value} time slots",
}
_OTHER_SIDE = {"area_width_m": "area_height_m", "area_height_m": "area_width_m"}


def mission_words(name: str, values: Mapping[str, float], scenario: str) -> str:
    """Words that state canonical field ``name`` at ``values[name]`` in a mission, e.g. ``"150 MB storage"``.

    :param name: the canonical field (:data:`FIELDS`).
    :param values: field -> value; an area's side reads the other side from it too (one phrase states both).
    :param scenario: the mission's scenario, for the noun of its nodes.
    :return: the words, or ``""`` for a field no phrase states.
    """
    template = _PHRASES.get(name)
    if template is None or values.get(name) is None:
        return ""
    other = values.get(_OTHER_SIDE.get(name, name), values[name])
    return template.format(value=_plain(values[name]), other=_plain(other), nodes=mission_scenario(scenario).node_noun)


def rewrite(query: StructuredQuery) -> str:
    """The paper's rewritten-query form (Sec. III-A, "Query Rewriting"), filled from the structured query."""
    values = query.values
    objective = OBJECTIVE_PHRASES.get(query.objective or "", "the stated objective")
    fleet = f"{values['n_uavs']} UAVs" if "n_uavs" in values else "multiple UAVs"
    nodes = values.get("n_nodes", "the")
    if query.scenario is None:
        task = f"serving {nodes} ground nodes"
    else:
        task = mission_scenario(query.scenario).task.format(nodes=nodes)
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
