"""The steps of ``armait run`` (:mod:`armait.run`), on one mission, end to end (``armait demo`` is the same
command on :data:`DEFAULT_MISSION`):

1. **Plan** (paper Algorithm 1): :func:`plan`, the agentic RAG planner turns the mission text into a spec and rl-zoo
   YAML.
2. **Train** (Algorithms 2-3): :func:`shipped_planner`, the shipped checkpoint that serves the mission (its scenario
   says which, :meth:`armait.scenarios.Scenario.shipped_planner`), or :func:`train`, rl-zoo's trainer running T-GRPO
   with the planned MAIT architecture on the YAML; :class:`TrainedPlanner` flies the trained model.
3. **Compare**: :func:`comparison_planners`, the learned planner and the scenario's classical baselines, and
   :func:`fly`, every one of them on the same held-out instances, scored by the env.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from armait.plan_cli import check_qdrant_path, mission_notes, render_outputs, write_outputs
from armait.scenarios import LEARNED, Scenario, get_scenario
from armait_envs.baselines import Baseline, PolicyBaseline
from armait_envs.contract import evaluate
from armait_envs.mec import UavMecEnv
from armait_rag.mission import validate_mission

DEFAULT_MISSION = (
    "Dispatch 4 UAVs to collect data from 50 IoT devices in a 1000 x 1000 m area, 150 MB storage per UAV, "
    "2550 mAh battery, minimising total energy consumption"
)


def plan(mission: str, out: Path, qdrant_path: str | None = None) -> tuple[Any, Path, list[str]]:
    """Run the offline agentic planner; write spec.yaml, hyperparams.yml and trace.json to ``out``.

    :param mission: the mission in plain language.
    :param out: the folder of the three files.
    :param qdrant_path: the knowledge base's Qdrant folder (default: under the user's cache directory).
    :return: the spec, the path of the hyperparameter file and the reader's notes (what it read differently from
        the words, or did not use), for the console.
    :raises ValueError: naming the mission or the folder that is wrong (a ``MissionError`` for the mission).
    """
    # Haystack and Qdrant: loaded by a run that plans, not by armait --help
    from armait_rag.agent import plan_mission
    from armait_rag.knowledge_base import KnowledgeBase

    validate_mission(mission)
    check_qdrant_path(qdrant_path)
    with KnowledgeBase(path=qdrant_path) as kb:
        kb.ingest()
        result = plan_mission(mission, kb, ask=None)
    write_outputs(out, render_outputs(result))
    return result.spec, out / "hyperparams.yml", mission_notes(result.trace)


def train(
    env_id: str,
    hyperparams: Path,
    log_folder: Path,
    timesteps: int,
    seed: int,
    threads: int,
    device: str = "cpu",
    extra_args: Sequence[str] = (),
) -> Path:
    """Train T-GRPO through rl-zoo (the same path as ``python train.py -conf ...``); return the saved model.

    :param device: the torch device it trains on (:func:`armait.devices.resolve_device`).
    :param extra_args: more ``train.py`` arguments, e.g. ``--progress`` for a progress bar.
    """
    # rl-zoo: loaded by a run that trains, not by armait --help
    from rl_zoo3.utils import EnvironmentName

    from armait.zoo.enjoy import find_run
    from armait.zoo.experiment import run_train

    argv = ["--algo", "tgrpo", "--env", env_id, "-conf", str(hyperparams), "-n", str(timesteps)]
    argv += ["--seed", str(seed), "-f", str(log_folder), "--num-threads", str(threads), "--eval-freq", "-1"]
    argv += ["--device", device]
    run_train([*argv, *extra_args])
    return find_run(log_folder, "tgrpo", env_id) / f"{EnvironmentName(env_id)}.zip"


class TrainedPlanner(PolicyBaseline):
    """A trained SB3 model behind the baselines' interface, so the env scores it exactly as it scores them.

    :param model: the loaded algorithm; it acts with its distribution's mode.
    """

    name = LEARNED

    def __init__(self, model: Any) -> None:
        self.model = model

    def act(self, obs: dict[str, Any], env: Any) -> Any:
        return self.model.predict(obs, deterministic=True)[0]


def mec_row(name: str, infos: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean figures of an MEC planner over episodes (final ``info`` dicts): the env's result row
    (``armait_envs.contract.ArmaitEnv.result_row``)."""
    return UavMecEnv.result_row(name, infos)


def shipped_planner(spec: Any, search: str, device: str = "cpu") -> Baseline | None:
    """The shipped checkpoint's planner for a spec it serves, else None, as its scenario picks it
    (:meth:`armait.scenarios.Scenario.shipped_planner`; Case 1 flies the continuous planner where it serves the
    mission, with its priced search, else the move-choice one).

    :param spec: the planned spec (its ``scenario`` and ``env_kwargs``).
    :param search: the Case 2 search preset.
    :param device: the torch device the planner runs on (:func:`armait.devices.resolve_device`).
    """
    return get_scenario(spec.scenario).shipped_planner(spec.env_kwargs, search, device)


def comparison_planners(learned: Baseline, scenario: Scenario, time_limit: float) -> dict[str, Baseline]:
    """The learned planner first, then the classical baselines of the scenario (:meth:`Scenario.baselines`)."""
    return {LEARNED: learned, **scenario.baselines(time_limit)}


def fly(
    planners: dict[str, Baseline],
    env: Any,
    instances: list[dict[str, Any]],
    seed: int,
    on_episode: Callable[[str, int, dict[str, Any]], None] | None = None,
) -> dict[str, list[dict[str, Any]]]:
    """Every planner on every instance, scored by ``env``: planner name -> the final ``info`` of each instance.

    :param on_episode: called with (planner, instance index, final info) after each episode, e.g. for progress.
    """
    results: dict[str, list[dict[str, Any]]] = {}
    for name, planner in planners.items():
        callback = None if on_episode is None else functools.partial(on_episode, name)
        _, results[name] = evaluate(planner, env, instances, name, seed=seed, on_episode=callback)
    return results
