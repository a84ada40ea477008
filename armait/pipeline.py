"""``armait demo``: the whole ARMAIT loop on one mission, end to end.

1. **Plan** (paper Algorithm 1): the agentic RAG planner turns the mission text into a spec and rl-zoo YAML.
2. **Train** (Algorithms 2-3): for a mission that a shipped checkpoint serves (data collection: same fleet size,
   N <= its ``max_devices``; MEC: M = 4 and 60 slots), the demo loads it (``armait.checkpoints``) and plans with it
   (data collection: with its inference search); with ``--train``, or for any other mission, rl-zoo's trainer runs
   T-GRPO with the planned MAIT architecture on the YAML.
3. **Compare**: the learned planner and the classical baselines fly the same held-out instances and the env scores
   all of them: PyVRP, savings, nearest, sweep and greedy4 routes for data collection (with one route plot per
   planner, PNG), the all-local, random, k-means-hover and greedy-move baselines for MEC. The table lands in
   ``--out`` as Markdown and CSV.

``--device`` is where the learned planner plans and T-GRPO trains (``auto``: CUDA when torch sees one).
"""

from __future__ import annotations

import argparse
import functools
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from envs.baselines import Baseline, PolicyBaseline
from envs.contract import evaluate, unwrapped_armait_env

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
    from armait.plan_cli import check_qdrant_path, mission_notes, render_outputs, write_outputs
    from rag.agent import plan_mission
    from rag.knowledge_base import KnowledgeBase
    from rag.mission import validate_mission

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

    name = "mait+tgrpo"

    def __init__(self, model: Any) -> None:
        self.model = model

    def act(self, obs: dict[str, Any], env: Any) -> Any:
        return self.model.predict(obs, deterministic=True)[0]


#: Columns of the MEC comparison table: (row key, header, format).
MEC_COLUMNS = (
    ("energy_j", "episode UE energy (J)", "{:.0f}"),
    ("offloaded", "offloaded tasks", "{:.1f}"),
    ("boundary_violations", "boundary violations", "{:.1f}"),
    ("solve_time_s", "time (s)", "{:.2f}"),
)


def mec_row(name: str, infos: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean figures of an MEC planner over episodes (final ``info`` dicts): the env's result row
    (``envs.contract.ArmaitEnv.result_row``)."""
    from envs.mec import UavMecEnv

    return UavMecEnv.result_row(name, infos)


def shipped_planner(spec: Any, search: str, device: str = "cpu") -> Baseline | None:
    """The shipped checkpoint's planner for a spec it serves, else None. Case 1 flies the continuous planner where it
    serves the mission (with its priced search), else the move-choice one (greedy).

    :param spec: the planned spec (its ``scenario`` and ``env_kwargs``).
    :param search: the Case 2 search preset.
    :param device: the torch device the planner runs on (:func:`armait.devices.resolve_device`).
    """
    from armait.checkpoints import (
        MEC_CONTINUOUS_SHIPPED,
        MEC_SHIPPED,
        SHIPPED,
        checkpoint_for,
        load_mec_continuous_planner,
        load_mec_planner,
        load_planner,
        shipped_path,
    )

    kwargs = spec.env_kwargs
    if spec.scenario == "mec":
        from envs.mec import UavMecEnv

        # The continuous planner (the paper's actions) first, then the move-choice one, whichever serves the mission.
        config = UavMecEnv(**kwargs).config
        for name, load in ((MEC_CONTINUOUS_SHIPPED, load_mec_continuous_planner), (MEC_SHIPPED, load_mec_planner)):
            if shipped_path(name).is_file():
                planner = load(device=device)
                if not planner.mismatches(config):
                    return planner
        return None
    if spec.scenario != "data_collection" or not SHIPPED:
        return None
    n_devices = int(kwargs.get("n_devices", 500))
    try:
        path = checkpoint_for(n_devices)
    except ValueError:
        return None
    return load_planner(path, search, n_devices=n_devices, polish=True, device=device)


def comparison_planners(learned: Baseline, env: Any, time_limit: float) -> dict[str, Baseline]:
    """The learned planner first, then the classical baselines of the env's case study (MEC: with the strongest
    non-learned ones, which price their moves on the coming slot, :data:`envs.mec_search.PRICED_BASELINES`)."""
    from envs.mec_baselines import MEC_BASELINES
    from envs.mec_search import PRICED_BASELINES
    from envs.solvers import make_solvers

    planners: dict[str, Baseline] = {"mait+tgrpo": learned}
    if unwrapped_armait_env(env).PLAN_KIND == "routes":
        planners.update(make_solvers(time_limit))
    else:
        planners.update({name: factory() for name, factory in {**MEC_BASELINES, **PRICED_BASELINES}.items()})
    return planners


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


def compare(learned: Baseline, spec: Any, out: Path, n_instances: int, seed: int, time_limit: float) -> str:
    """Fly the learned planner and the classical baselines on held-out instances; write the table (and, for the
    data-collection env, one route plot per planner)."""
    import gymnasium as gym

    from armait.evaluation import mission_instances
    from armait.outputs import ROUTE_COLUMNS, save_route_plot, write_tables

    env = unwrapped_armait_env(gym.make(spec.env_id, **spec.env_kwargs))
    instances = mission_instances(env, n_instances, seed)
    routing = env.PLAN_KIND == "routes"
    results = fly(comparison_planners(learned, env, time_limit), env, instances, seed)
    rows = []
    for name, infos in results.items():
        if routing:
            save_route_plot(out / f"routes_{name}.png", instances[0], infos[0], name)
        rows.append(env.result_row(name, infos))
    return write_tables(out, rows, ROUTE_COLUMNS if routing else MEC_COLUMNS, label="planner")


def run_demo(args: argparse.Namespace) -> int:
    """Handler of ``armait demo``.

    :param args: the parsed ``armait demo`` arguments.
    :return: 0.
    :raises ValueError: naming the option or the mission that is wrong.
    """
    from armait.checkpoints import SEARCH_PRESETS
    from armait.devices import resolve_device

    device = resolve_device(args.device)  # first: a device this machine lacks fails before anything is written
    if args.search not in SEARCH_PRESETS:
        raise ValueError(f"--search must be one of {list(SEARCH_PRESETS)}, got {args.search!r}")
    if args.timesteps < 1 or args.instances < 1 or not args.time_limit > 0:
        raise ValueError(
            f"--timesteps and --instances must be >= 1 and --time-limit > 0, got {args.timesteps}, "
            f"{args.instances}, {args.time_limit}"
        )
    from armait.outputs import check_output_target

    out = check_output_target(args.out, "--out")  # never into the installed package
    # MissionError is a ValueError: armait.cli reports it as "armait demo: error: ..." with exit status 2
    spec, hyperparams, notes = plan(args.mission, out / "plan", args.qdrant_path)
    print(
        f"[1/3] plan: {spec.env_id} {spec.env_kwargs}; MAIT {spec.model.n_layers} layers at "
        f"{spec.model.attention_ratio} attention, {spec.model.head} head; T-GRPO G={spec.training.group_size}"
    )
    for note in notes:
        print(f"      note: {note}")
    learned = None if args.train else shipped_planner(spec, args.search, device)
    if learned is not None:
        meta = learned.metadata
        print(
            f"[2/3] learned planner: shipped checkpoint {meta.get('checkpoint')} (recipe {meta.get('recipe')}, "
            f"{meta.get('timesteps')} training steps, "
            f"seed {meta.get('seed')}), {args.search} search; --train trains from scratch instead",
            flush=True,
        )
    else:
        from sb3_tgrpo import TGRPO

        print(f"[2/3] train: T-GRPO for {args.timesteps} steps (rl-zoo, {hyperparams})", flush=True)
        model_path = train(spec.env_id, hyperparams, out / "logs", args.timesteps, args.seed, args.threads, device)
        learned = TrainedPlanner(TGRPO.load(model_path, device=device))
    print(f"[3/3] compare on {args.instances} held-out instances", flush=True)
    print(compare(learned, spec, out, args.instances, args.seed, args.time_limit))
    logs = f"{out}/logs/, " if (out / "logs").exists() else ""
    print(f"wrote {out}/plan/, {logs}{out}/energy.md, {out}/energy.csv (and route plots for routing missions)")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``armait demo``."""
    from armait.devices import add_device_argument

    demo = subparsers.add_parser("demo", help="plan a mission, train MAIT with T-GRPO, compare with classical solvers")
    demo.add_argument("--mission", default=DEFAULT_MISSION, help="the mission in plain language")
    demo.add_argument("--train", action="store_true", help="train from scratch even when a checkpoint serves")
    demo.add_argument("--search", default="augment", help="the shipped planner's search: greedy, sample, augment")
    demo.add_argument("--timesteps", type=int, default=30_000, help="T-GRPO training steps (with --train)")
    demo.add_argument("--instances", type=int, default=5, help="held-out instances for the comparison")
    demo.add_argument("--time-limit", type=float, default=2.0, help="PyVRP search seconds per instance")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--threads", type=int, default=-1, help="torch threads (-1: torch default)")
    demo.add_argument("--out", default="demo_out", help="output folder")
    demo.add_argument("--qdrant-path", default=None, help="knowledge-base folder (default: the user cache dir)")
    add_device_argument(demo)
    demo.set_defaults(handler=run_demo)
