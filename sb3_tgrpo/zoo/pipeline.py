"""``armait demo``: the whole ARMAIT loop on one mission, end to end.

1. **Plan** (paper Algorithm 1): the agentic RAG planner turns the mission text into a spec and rl-zoo YAML.
2. **Train** (Algorithms 2-3): rl-zoo's trainer runs T-GRPO with the planned MAIT architecture on that YAML.
3. **Compare**: the trained planner and the classical solvers (PyVRP, sweep, greedy) fly the same held-out
   instances; the env scores all of them. Route plots (PNG) and an energy table (Markdown, CSV) land in ``--out``.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path
from typing import Any

DEFAULT_MISSION = (
    "Dispatch 4 UAVs to collect data from 50 IoT devices in a 1000 x 1000 m area, 150 MB storage per UAV, "
    "2550 mAh battery, minimising total energy consumption"
)


def plan(mission: str, out: Path, seed: int) -> tuple[Any, Path]:
    """Run the offline agentic planner; write spec.yaml, hyperparams.yml and trace.json to ``out``."""
    from rag.agent import plan_mission
    from rag.cli import render_outputs, write_outputs
    from rag.knowledge_base import KnowledgeBase
    from rag.mission import validate_mission

    validate_mission(mission)
    with KnowledgeBase() as kb:
        kb.ingest()
        result = plan_mission(mission, kb, ask=None)
    write_outputs(out, render_outputs(result))
    return result.spec, out / "hyperparams.yml"


def train(env_id: str, hyperparams: Path, log_folder: Path, timesteps: int, seed: int, threads: int) -> Path:
    """Train T-GRPO through rl-zoo (the same path as ``python train.py -conf ...``); return the saved model."""
    from rl_zoo3.utils import EnvironmentName

    from sb3_tgrpo.zoo.enjoy import find_run
    from sb3_tgrpo.zoo.experiment import run_train

    argv = ["--algo", "tgrpo", "--env", env_id, "-conf", str(hyperparams), "-n", str(timesteps)]
    argv += ["--seed", str(seed), "-f", str(log_folder), "--num-threads", str(threads), "--eval-freq", "-1"]
    run_train(argv)
    return find_run(log_folder, "tgrpo", env_id) / f"{EnvironmentName(env_id)}.zip"


def fly_policy(model: Any, env: Any, instance: dict[str, Any]) -> dict[str, Any]:
    """One deterministic episode of a trained model on an explicit instance; the final ``info``."""
    import time

    obs, _ = env.reset(options={"instance": instance})
    start, done, info = time.perf_counter(), False, {}
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    return {**info, "solve_time_s": time.perf_counter() - start}


def compare(model_path: Path, spec: Any, out: Path, n_instances: int, seed: int, time_limit: float) -> str:
    """Fly the trained model and the classical solvers on held-out instances; write plots and tables."""
    import gymnasium as gym

    from envs.cli import save_route_plot, write_energy_tables
    from envs.solvers import SOLVERS, PyVrpSolver
    from sb3_tgrpo import TGRPO

    env = gym.make(spec.env_id, **spec.env_kwargs).unwrapped
    model = TGRPO.load(model_path, device="cpu")
    instances = [env.sample_instance(seed + 10_000 + k) for k in range(n_instances)]
    planners: dict[str, Any] = {"mait+tgrpo": None}
    for name, factory in SOLVERS.items():
        planners[name] = PyVrpSolver(time_limit_s=time_limit) if name == "pyvrp" else factory()
    rows = []
    for name, solver in planners.items():
        infos = [
            fly_policy(model, env, instance) if solver is None else solver.evaluate(env, instance, seed=seed)
            for instance in instances
        ]
        save_route_plot(out / f"routes_{name}.png", instances[0], infos[0], name)
        rows.append(
            {
                "planner": name,
                "energy_wh": statistics.mean(info["energy_wh"] for info in infos),
                "energy_flight_j": statistics.mean(info["energy_flight_j"] for info in infos),
                "energy_hover_j": statistics.mean(info["energy_hover_j"] for info in infos),
                "uncollected": statistics.mean(info["uncollected"] for info in infos),
                "solve_time_s": statistics.mean(info["solve_time_s"] for info in infos),
            }
        )
    return write_energy_tables(out, rows, label="planner")


def run_demo(args: argparse.Namespace) -> int:
    """Handler of ``armait demo``."""
    from rag.mission import MissionError

    if args.timesteps < 1 or args.instances < 1 or not args.time_limit > 0:
        print(
            f"armait demo: --timesteps and --instances must be >= 1 and --time-limit > 0, got {args.timesteps}, "
            f"{args.instances}, {args.time_limit}"
        )
        return 2
    out = Path(args.out)
    try:
        spec, hyperparams = plan(args.mission, out / "plan", args.seed)
    except (MissionError, ValueError) as error:
        print(f"armait demo: {error}")
        return 2
    print(
        f"[1/3] plan: {spec.env_id} {spec.env_kwargs}; MAIT {spec.model.n_layers} layers at "
        f"{spec.model.attention_ratio} attention, {spec.model.head} head; T-GRPO G={spec.training.group_size}"
    )
    print(f"[2/3] train: T-GRPO for {args.timesteps} steps (rl-zoo, {hyperparams})", flush=True)
    model_path = train(spec.env_id, hyperparams, out / "logs", args.timesteps, args.seed, args.threads)
    print(f"[3/3] compare on {args.instances} held-out instances", flush=True)
    print(compare(model_path, spec, out, args.instances, args.seed, args.time_limit))
    print(f"wrote {out}/plan/, {out}/logs/, {out}/routes_*.png, {out}/energy.md, {out}/energy.csv")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``armait demo``."""
    demo = subparsers.add_parser("demo", help="plan a mission, train MAIT with T-GRPO, compare with classical solvers")
    demo.add_argument("--mission", default=DEFAULT_MISSION, help="the mission in plain language")
    demo.add_argument("--timesteps", type=int, default=30_000, help="T-GRPO training steps")
    demo.add_argument("--instances", type=int, default=5, help="held-out instances for the comparison")
    demo.add_argument("--time-limit", type=float, default=2.0, help="PyVRP search seconds per instance")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--threads", type=int, default=-1, help="torch threads (-1: torch default)")
    demo.add_argument("--out", default="demo_out", help="output folder")
    demo.set_defaults(handler=run_demo)
