"""Mission intake: validation, parsing and rewriting (no model, no Qdrant)."""

from __future__ import annotations

import os

os.environ.setdefault("HAYSTACK_TELEMETRY_ENABLED", "False")

import pytest

from armait_rag.examples import PAPER_EXAMPLE as EXAMPLE
from armait_rag.mission import MAX_MISSION_CHARS, MissionError, parse_mission, rewrite, to_number


@pytest.mark.parametrize(
    ("text", "value"),
    [("1,000", 1000.0), ("2 × 10^9", 2e9), ("2 x 10^{10}", 2e10), ("1e6", 1e6), ("four", 4.0), ("0.2", 0.2)],
)
def test_to_number(text, value):
    assert to_number(text) == value


@pytest.mark.parametrize(
    ("mission", "message"),
    [
        ("", "empty"),
        ("   \n\t ", "empty"),
        ("asdf !!! 123 ###", "does not read as a task description"),
        ("%%%% 12345 $$$$ 999", "does not read as a task description"),
        ("lorem ipsum dolor sit amet consectetur", "does not mention UAVs"),
        ("dispatch 4 UAVs\x00 now please", "control characters"),
        ("UAVs " * (MAX_MISSION_CHARS // 5 + 1), "characters long"),
        ("x" * (1 << 20), "characters long"),
    ],
)
def test_bad_missions_are_refused_with_a_reason(mission, message):
    with pytest.raises(MissionError, match=message):
        parse_mission(mission)


def test_paper_example_mission_parses_what_it_states():
    query = parse_mission(EXAMPLE)
    assert query.scenario == "data_collection"
    assert query.objective == "energy"
    assert query.values == {"n_uavs": 10, "n_nodes": 100}
    # The paper's rewritten form (Sec. III-A, "Query Rewriting").
    assert rewrite(query) == (
        "Based on the criterion of minimizing energy consumption, construct a multi-UAV trajectory planning model "
        "using reinforcement learning to coordinate the flight paths of 10 UAVs for efficient data collection from "
        "100 IoT devices in a target area."
    )


def test_units_are_normalised():
    query = parse_mission(
        "Send five drones over a 2 km by 1 km field to collect data from 80 sensors, each with a 1 GB storage "
        "buffer, a 5000 mAh 14.8 V battery, flying at 36 km/h at an altitude of 30 m; minimise energy."
    )
    assert query.values["n_uavs"] == 5
    assert query.values["n_nodes"] == 80
    assert (query.values["area_width_m"], query.values["area_height_m"], query.values["area_m"]) == (2000, 1000, 2000)
    assert query.values["storage_mb"] == 1024.0
    assert query.values["battery_mah"] == 5000.0 and query.values["battery_v"] == 14.8
    assert query.values["speed_mps"] == pytest.approx(10.0)
    assert query.values["height_m"] == 30.0
    assert query.notes  # the non-square area is reported


def test_mec_ranges_and_scenario():
    query = parse_mission(
        "Four UAVs serve 50 user equipments (UEs) offloading tasks of between 10 and 50 KB needing 2 × 10^9 to "
        "2 × 10^10 CPU cycles over 30 time slots in a 400 × 400 m area; minimise UE energy."
    )
    assert query.scenario == "mec"
    assert query.values["n_nodes"] == 50 and query.values["n_slots"] == 30
    assert (query.values["task_kb_low"], query.values["task_kb_high"]) == (10.0, 50.0)
    assert (query.values["cycles_low"], query.values["cycles_high"]) == (2e9, 2e10)


def test_ambiguous_scenario_and_objective_stay_unknown():
    query = parse_mission("Fly 3 UAVs around the campus and report back")
    assert query.scenario is None and query.objective is None
