"""The mission reader never guesses (issue 13): bad numbers and conflicts are asked, every value keeps its words, and
the labelled set of ``tests/data/missions.json`` is read at >= 97 % per slot with no confident wrong value.

No Qdrant here; the semantic match loads the shipped MiniLM once (the evaluation test), the rest is rules only.
"""

from __future__ import annotations

import os

os.environ.setdefault("HAYSTACK_TELEMETRY_ENABLED", "False")

import pytest

from armait_rag.mission import parse_mission, to_number
from armait_rag.reader_eval import ASK, load_cases, read_slots, score


def _read(text: str) -> dict:
    return read_slots(parse_mission(text, embedder=None))


def test_bad_numbers_are_asked_never_rewritten():
    query = parse_mission(
        "Dispatch -5 UAVs to collect data from 10^9 IoT devices in a 1000 x 1000 m area, storage -150 MB, "
        "2550 mAh battery, minimise energy",
        embedder=None,
    )
    # Before: 5 UAVs, 9 devices and 150 MB, planned with exit 0.
    assert "n_uavs" not in query.values and "n_nodes" not in query.values and "storage_mb" not in query.values
    issues = {issue.field: issue.message for issue in query.issues}
    assert "-5" in issues["n_uavs"] and "negative" in issues["n_uavs"]
    assert "10^9" in issues["n_nodes"]
    assert "-150" in issues["storage_mb"]
    assert query.values["battery_mah"] == 2550.0


@pytest.mark.parametrize(
    ("text", "slot", "word"),
    [
        ("Dispatch 4 UAVs to collect data from 1000000000 IoT devices, minimise energy", "n_nodes", "bound 5000"),
        ("Send 0 drones to collect data from 100 sensors, minimise energy", "n_uavs", "zero"),
        ("Send 2.5 drones to collect data from 100 sensors, minimise energy", "n_uavs", "whole number"),
        ("Use 4 UAVs to collect data from 1e3 IoT devices, minimise energy", "n_nodes", "exponent"),
        ("Four UAVs collect data from 100 sensors in a 1000 m area, minimise energy", "area", "one length"),
        ("Four UAVs collect data from 100 sensors in a 1000 x 1000 area, minimise energy", "area", "no unit"),
    ],
)
def test_absurd_or_unclear_values_are_asked(text, slot, word):
    query = parse_mission(text, embedder=None)
    assert read_slots(query)[slot] == ASK
    names = {"area": "area_m"}.get(slot, slot)
    assert word in query.issue_for(names).message


def test_two_values_for_one_quantity_is_a_question_naming_both():
    query = parse_mission(
        "Dispatch 3 UAVs to collect data from 50 IoT devices in a 1000 x 1000 m area; the 5 UAVs minimise energy",
        embedder=None,
    )
    assert "n_uavs" not in query.values  # before: 3, silently
    message = query.issue_for("n_uavs").message
    assert "'3 UAVs'" in message and "'5 UAVs'" in message


def test_every_value_keeps_the_words_it_came_from():
    query = parse_mission(
        "Three quadcopters should gather readings from two hundred and fifty sensors in a 400 m square; each drone "
        "can carry 200 MB and has a 28 Wh battery. Keep energy use as low as possible.",
        embedder=None,
    )
    assert query.values == {
        "n_uavs": 3,
        "n_nodes": 250,
        "area_width_m": 400.0,
        "area_height_m": 400.0,
        "area_m": 400.0,
        "storage_mb": 200.0,
        "uav_energy_j": 28 * 3600.0,
    }
    assert query.sources["n_uavs"] == "Three quadcopters"
    assert query.sources["n_nodes"] == "two hundred and fifty sensors"
    assert query.sources["area_m"] == "400 m square"
    assert query.sources["storage_mb"] == "200 MB"
    assert query.sources["objective"] == "energy use as low"
    assert set(query.values) <= set(query.sources)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("Send 2 drones over a 2 km by 1 km field to collect sensor data", {"area": [2000.0, 1000.0]}),
        ("Five quadcopters collect data from 40 nodes", {"n_uavs": 5, "n_nodes": 40}),
        ("Four UAVs serve 30 users offloading tasks over 60 time slots", {"n_nodes": 30, "n_slots": 60}),
        ("Drones collect data; each UAV holds up to 1 GB of data", {"storage_mb": 1024.0}),
        ("Drones with 2.55 Ah batteries flying at 36 km/h collect data", {"battery_mah": 2550.0, "speed_mps": 10.0}),
        ("Drones collect data from sensors in an area of 4 km2", {"area": [2000.0, 2000.0]}),
        ("Drones serve UEs with edge computing; each UAV moves at most 20 m per slot", {"max_distance_m": 20.0}),
    ],
)
def test_everyday_phrasings(text, expected):
    said = _read(text)
    for slot, value in expected.items():
        assert said[slot] == pytest.approx(value)


def test_a_bare_data_amount_is_not_taken_for_the_storage():
    said = _read("Four UAVs, 100 IoT devices, 1000 m by 1000 m, 150 MB, 2550 mAh, minimise energy, collect data.")
    assert "storage_mb" not in said and said["battery_mah"] == 2550.0


def test_several_objectives_are_asked():
    query = parse_mission(
        "Four UAVs collect data from 100 sensors; minimise energy and minimise latency", embedder=None
    )
    assert query.objective is None and "energy" in query.issue_for("objective").message


def test_to_number_reads_exponents_exactly():
    assert to_number("10^9") == 1e9  # before: the reader took the 9
    assert to_number("two hundred and fifty") == 250.0
    assert to_number("10k") == 10_000.0
    assert to_number("1,2") == 1.2  # before: 12 (a decimal comma since issue 39, never the digits run together)
    with pytest.raises(ValueError):
        to_number("1,2,3")


def test_the_labelled_missions_are_read_right():
    cases = load_cases()
    assert len(cases) >= 80
    assert sum(any(v == ASK for v in case["expect"].values()) for case in cases) >= 20  # missions to ask about
    scores = score(cases)
    wrong = [line for entry in scores.values() for line in entry.wrong_cases]
    assert wrong == []
    right, total = sum(e.right for e in scores.values()), sum(e.total for e in scores.values())
    assert right / total >= 0.97, {slot: vars(entry) for slot, entry in scores.items()}
    for slot, entry in scores.items():
        assert entry.total == 0 or entry.right / entry.total >= 0.9, (slot, vars(entry))


# ------------------------------------------------------------------ issue 26: silent misreadings
@pytest.mark.parametrize(("written", "count"), [("1.000", 1000), ("1,000", 1000), ("4.500", 4500)])
def test_a_thousands_separator_in_a_count_is_read_as_such(written, count):
    query = parse_mission(f"Dispatch 4 UAVs to collect data from {written} IoT devices", embedder=None)
    # before: "1.000 IoT devices" became n_nodes 1, and "4.500" a fractional count, with no note
    assert query.values["n_nodes"] == count
    if "." in written:
        assert f"'{written} IoT devices' is read as {count} (a thousands separator)" in query.notes
    assert to_number("1.000.000") == 1e6  # only a thousands separator repeats


def test_a_quantity_with_a_dot_every_three_digits_is_asked():
    query = parse_mission("Dispatch 4 UAVs to collect data; each UAV can store 2.500 MB", embedder=None)
    assert "storage_mb" not in query.values  # 2.5 MB or 2500 MB: never one of them silently
    assert "'2.500' could be 2.5 or 2500" in query.issue_for("storage_mb").message
    query = parse_mission("Dispatch 4 UAVs with 28.305 Wh batteries to collect data from 1.234 sensors", embedder=None)
    assert query.values["uav_energy_j"] == pytest.approx(28.305 * 3600)  # a last digit other than 0: a decimal
    assert "'1.234' is not a whole number" in query.issue_for("n_nodes").message  # so never one sensor silently


@pytest.mark.parametrize(
    ("phrase", "words"),
    [("between 3 and 5 UAVs", "between 3 and 5 UAVs"), ("3-5 drones", "3-5 drones"), ("3 or 4 UAVs", "3 or 4 UAVs")],
)
def test_a_count_given_as_a_range_is_asked(phrase, words):
    query = parse_mission(f"Dispatch {phrase} to collect data from 50 IoT devices", embedder=None)
    assert "n_uavs" not in query.values  # before: 5, the upper end, with no note
    assert query.issue_for("n_uavs").message == f"{words!r} gives a range: say how many"
    assert query.values["n_nodes"] == 50


def test_a_percentage_is_noted_as_not_used():
    query = parse_mission("4 UAVs collect 80% of the data from 50 sensors; keep the battery at 50 %", embedder=None)
    assert query.values == {"n_uavs": 4, "n_nodes": 50}
    assert "'80%' is not used: no parameter of the planner takes a percentage" in query.notes  # before: silent
    assert "'50 %' is not used: no parameter of the planner takes a percentage" in query.notes


@pytest.mark.parametrize(
    ("data", "low", "high"),
    [("each device holds 500 MB of data", 500.0, 500.0), ("holding between 300 and 500 MB of data each", 300.0, 500.0)],
)
def test_the_data_a_device_holds_is_not_taken_for_the_storage(data, low, high):
    query = parse_mission(f"4 UAVs collect data from 50 IoT devices {data}, UAV storage is 200 MB", embedder=None)
    # before: the first was dropped (a note in the trace only), the second asked about as a storage range
    assert (query.values["data_mb_low"], query.values["data_mb_high"]) == (low, high)
    assert query.values["storage_mb"] == 200.0 and query.issues == []


# ------------------------------------------------------------------ issue 39 item 10: numbers as people write them
_BASE = "Dispatch 4 UAVs to collect data from 100 IoT devices in a 1000 x 1000 m area"


@pytest.mark.parametrize(
    ("phrase", "field", "value", "note"),
    [
        # before: 5.0, 5.0 and 5 MB, each with exit 0 and no question
        ("150,5 MB storage", "storage_mb", 150.5, "'150,5' is read as 150.5 (a decimal comma)"),
        ("2550,5 mAh battery", "battery_mah", 2550.5, "'2550,5' is read as 2550.5 (a decimal comma)"),
        ("5,5 MB storage", "storage_mb", 5.5, "'5,5' is read as 5.5 (a decimal comma)"),
        ("1.000,5 MB storage", "storage_mb", 1000.5, "'1.000,5' is read as 1000.5 (a decimal comma)"),
        ("2,550 mAh battery", "battery_mah", 2550.0, None),  # a thousands separator, as before
        ("2\u2009550 mAh battery", "battery_mah", 2550.0, "'2 550' is read as 2550 (digits grouped by a thin space)"),
        (
            "2\u202f550 mAh battery",
            "battery_mah",
            2550.0,
            "'2 550' is read as 2550 (digits grouped by a narrow no-break space)",
        ),
        ("2'550 mAh battery", "battery_mah", 2550.0, '"2\'550" is read as 2550 (digits grouped by an apostrophe)'),
        (
            "2\u2019550 mAh battery",
            "battery_mah",
            2550.0,
            "'2\u2019550' is read as 2550 (digits grouped by an apostrophe)",
        ),
        ("2 550,5 mAh battery", "battery_mah", 2550.5, "(digits grouped by a space and a decimal comma)"),
        # 150 megabits = 150 / 8 megabytes
        ("150 Mb storage", "storage_mb", 18.75, "'150 Mb' is read as megabits: 18.75 MB (write MB for megabytes)"),
        ("150 Mbit storage", "storage_mb", 18.75, "'150 Mbit' is read as megabits: 18.75 MB"),
        ("150 megabits of storage", "storage_mb", 18.75, "'150 megabits' is read as megabits: 18.75 MB"),
        ("1 Gb storage", "storage_mb", 128.0, "'1 Gb' is read as gigabits: 128 MB"),  # 1024 MB / 8
        ("150 MB storage", "storage_mb", 150.0, None),
        ("150 mb storage", "storage_mb", 150.0, None),  # how people type megabytes
        ("150 MiB storage", "storage_mb", 150.0, None),
        ("0,5 GB storage", "storage_mb", 512.0, "'0,5' is read as 0.5 (a decimal comma)"),
        ("2550 mA h battery", "battery_mah", 2550.0, None),
        ("2,55 Ah battery", "battery_mah", 2550.0, "'2,55' is read as 2.55 (a decimal comma)"),
    ],
)
def test_numbers_and_units_as_people_write_them(phrase, field, value, note):
    query = parse_mission(f"{_BASE}, {phrase}, minimise energy", embedder=None)
    assert query.values[field] == pytest.approx(value) and query.issues == []
    if note is None:
        assert query.notes == []
    else:
        assert any(note in line for line in query.notes), query.notes


def test_grouped_and_decimal_comma_numbers_elsewhere():
    query = parse_mission(
        "Dispatch 4 UAVs to collect data from 1\u202f000 IoT devices in a 1,5 km x 1,5 km area holding between "
        "0,2 and 1,5 MB of data each, 150 MB storage, 2550 mAh battery",
        embedder=None,
    )
    assert query.values["n_nodes"] == 1000 and query.values["area_m"] == 1500.0  # before: '5 km' gives one length
    assert (query.values["data_mb_low"], query.values["data_mb_high"]) == (0.2, 1.5)
    query = parse_mission("Four UAVs serve 50 UEs offloading tasks of between 80 and 400 Kb each", embedder=None)
    assert (query.values["task_kb_low"], query.values["task_kb_high"]) == (10.0, 50.0)  # kilobits: an eighth
    assert "'between 80 and 400 Kb' is read as kilobits: 10 to 50 KB (write KB for kilobytes)" in query.notes


@pytest.mark.parametrize(("written", "count"), [("10 000", 10000), ("2'000", 2000), ("4\u2009500", 4500)])
def test_a_count_grouped_by_spaces_says_what_was_read(written, count):
    query = parse_mission(f"Dispatch 4 UAVs to collect data from {written} IoT devices", embedder=None)
    # before: "'000' is zero", a question about digits nobody wrote alone
    assert not any("'000'" in line for line in [*query.notes, *(issue.message for issue in query.issues)])
    assert any(f"is read as {count}" in note for note in query.notes), query.notes
    if count <= 5000:
        assert query.values["n_nodes"] == count
    else:
        assert query.issue_for("n_nodes").message == f"{count} is above the bound 5000"


def test_a_decimal_comma_in_a_count_is_asked_never_cut():
    query = parse_mission("Dispatch 3,5 UAVs to collect data from 100 IoT devices", embedder=None)
    assert "n_uavs" not in query.values  # before: 5 UAVs
    assert query.issue_for("n_uavs").message == "'3,5' is not a whole number"


@pytest.mark.parametrize(
    ("text", "value"), [("150,5", 150.5), ("10 000", 10_000.0), ("2\u2009550", 2550.0), ("2'550,5", 2550.5)]
)
def test_to_number_reads_commas_and_groups(text, value):
    assert to_number(text) == value  # --set values and the answers to questions read as the mission does


def test_the_words_a_refusal_offers_read_back_as_the_papers_values():
    from armait_rag import cards
    from armait_rag.knowledge_base import markdown_documents, parse_rules
    from armait_rag.mission import mission_words

    scenarios = [
        rule for doc in markdown_documents() for rule in parse_rules(doc.content) if rule["kind"] == "scenario"
    ]
    assert {rule["scenario"] for rule in scenarios} == {"data_collection", "mec"}
    for rule in scenarios:
        params = cards.env_card(rule["env_id"]).param_map
        fields = {name: env for name, env in rule["mission_fields"].items() if env in params}
        defaults = {name: params[env].default for name, env in fields.items()}
        field_of = {env: name for name, env in fields.items()}
        assert all(mission_words(field_of[env], defaults, rule["scenario"]) for env in rule["critical"])
        words = {env: mission_words(name, defaults, rule["scenario"]) for name, env in fields.items()}
        stated = {env: params[env].default for env, text in words.items() if text}
        phrases = dict.fromkeys(text for text in words.values() if text)
        query = parse_mission("Dispatch UAVs, minimise energy, " + ", ".join(phrases), embedder=None)
        read = {env: query.values[name] for name, env in fields.items() if name in query.values}
        assert read == stated and query.issues == [], (rule["scenario"], phrases)
