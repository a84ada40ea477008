"""docs/extending.md, done as it says: a third scenario (:mod:`toy_scenario`: one UAV patrols beacons) is registered
by importing its one module, trained with T-GRPO + MAIT through rl-zoo for a few thousand steps, and planned with
through ``armait solve`` and ``armait run``'s comparison, table and report summary."""

from __future__ import annotations

import csv
import json
import os
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

os.environ.setdefault("HAYSTACK_TELEMETRY_ENABLED", "False")

import gymnasium as gym  # noqa: E402
import pytest  # noqa: E402
import toy_scenario  # noqa: E402 - registers the scenario, as importing a scenario's module does
import yaml  # noqa: E402

from armait import pipeline, run  # noqa: E402
from armait.cli import build_parser, main  # noqa: E402
from armait.outputs import write_tables  # noqa: E402
from armait.report import format_cells  # noqa: E402
from armait.scenarios import LEARNED, get_scenario, register_scenario, scenario_of  # noqa: E402
from armait_policies.policies import MaitPolicy  # noqa: E402
from armait_rag.mission import parse_mission, rewrite  # noqa: E402
from armait_rag.scenarios import scenario_names  # noqa: E402
from sb3_tgrpo import TGRPO  # noqa: E402

#: The guide's training run: T-GRPO + MAIT through rl-zoo, groups of 8 rollouts of one instance.
TIMESTEPS = 2_000
HYPERPARAMS = {
    toy_scenario.ENV_ID: {
        "n_envs": 8,
        "n_timesteps": TIMESTEPS,
        "policy": "MaitPolicy",
        "architecture": "mait-32-2",
        "group_size": 8,
        "batch_size": None,
        "n_epochs": 1,
        "learning_rate": 1e-3,
        "gamma": 1.0,
        "loss_aggregation": "token",
        "kl_coef": 0.0,
        "max_grad_norm": 1.0,
    }
}
BASELINES = ["nearest", "in-order"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The model of the guide's training run, as ``armait run --train`` trains it (:func:`armait.pipeline.train`)."""
    folder = tmp_path_factory.mktemp("patrol")
    (folder / "hyperparams.yml").write_text(yaml.safe_dump(HYPERPARAMS))
    return pipeline.train(
        toy_scenario.ENV_ID, folder / "hyperparams.yml", folder / "logs", TIMESTEPS, 0, 1, "cpu", ["--verbose", "0"]
    )


def test_importing_the_module_registers_the_scenario_everywhere() -> None:
    scenario = get_scenario("patrol")
    assert scenario is toy_scenario.SCENARIO
    assert scenario_of(scenario.make_env({})) is scenario
    assert "patrol" in scenario_names()  # the mission reader's and the planner's
    query = parse_mission("Send 1 UAV to patrol 6 nodes in a 500 x 500 m area, minimising energy", embedder=False)
    assert query.scenario == "patrol" and "patrolling 6 beacons" in rewrite(query)
    solve = build_parser().commands["solve"]
    assert "patrol" in next(action for action in solve._actions if action.dest == "scenario").choices


def test_training_writes_a_tgrpo_model_of_mait(trained: Path) -> None:
    model = TGRPO.load(trained, device="cpu")
    assert isinstance(model.policy, MaitPolicy)
    assert model.num_timesteps >= TIMESTEPS


def test_armait_solve_plans_with_the_trained_model(trained: Path, tmp_path: Path) -> None:
    out = tmp_path / "solve.json"
    argv = ["solve", "--scenario", "patrol", "--seeds", "1,2", "--json", str(out), "--checkpoint", str(trained)]
    assert main(argv) == 0
    rows = json.loads(out.read_text())["results"]
    assert [(row["seed"], row["planner"]) for row in rows] == [
        (seed, name) for seed in (1, 2) for name in [LEARNED, *BASELINES]
    ]
    # each row is the env's score of that planner's tour: flown again, the learned tour costs the same
    env = get_scenario("patrol").make_env({})
    planner = pipeline.TrainedPlanner(TGRPO.load(trained, device="cpu"))
    for row in rows[:: len(BASELINES) + 1]:
        info = planner.evaluate(env, env.sample_instance(row["seed"]), seed=row["seed"])
        assert info["episode_energy_j"] == pytest.approx(row["energy_j"], rel=1e-12)
    assert main(["solve", "--scenario", "patrol", "--json", str(out)]) == 2  # no --seeds


def test_armait_run_compares_and_reports_the_scenario(trained: Path, tmp_path: Path) -> None:
    learned = pipeline.TrainedPlanner(TGRPO.load(trained, device="cpu"))
    spec = SimpleNamespace(scenario="patrol", env_id=toy_scenario.ENV_ID, env_kwargs={})
    comparison = run.compare(learned, spec, SimpleNamespace(instances=2, seed=0, time_limit=1.0), lambda line: None)
    assert comparison["scenario"] is get_scenario("patrol")
    assert list(comparison["results"]) == [LEARNED, *BASELINES]
    assert all(len(infos) == 2 for infos in comparison["results"].values())
    scenario, env = comparison["scenario"], comparison["env"]
    rows = [env.result_row(name, infos) for name, infos in comparison["results"].items()]
    header = ["planner", *(title for _, title, _ in scenario.columns)]
    summary = scenario.summary(header, format_cells(rows, scenario.columns), 2, "trained here")
    best = min(rows[1:], key=lambda row: row["energy_j"])["planner"]
    write_tables(tmp_path, rows, scenario.columns, label="planner")
    with (tmp_path / "energy.csv").open() as stream:
        table = list(csv.DictReader(stream))
    assert [row["planner"] for row in table] == [LEARNED, *BASELINES] and set(table[0]) >= {"energy_j", "tour_m"}
    assert summary.startswith("The learned planner (trained here) uses") and f"the best baseline, {best}," in summary


def test_the_registries_refuse_what_they_cannot_look_up() -> None:
    with pytest.raises(ValueError, match=r"scenario must be one of \['data_collection', 'mec', 'patrol'.*'nowhere'"):
        get_scenario("nowhere")
    with pytest.raises(ValueError, match="scenario 'patrol' is registered already"):
        register_scenario(toy_scenario.PatrolScenario())
    with pytest.raises(ValueError, match="'Patrol Two'"):
        replace(toy_scenario.PatrolScenario.mission, name="Patrol Two")
    with pytest.raises(ValueError, match="task must hold"):
        replace(toy_scenario.PatrolScenario.mission, task="patrolling beacons")
    with pytest.raises(TypeError, match="expected an armait env"):
        scenario_of(gym.make("CartPole-v1"))
