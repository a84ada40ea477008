"""Classical baselines on seeded instances: mean and std of energy, uncollected devices and solve time.

    python benchmarks/classical.py                      # both envs, the issue's full tables
    python benchmarks/classical.py --quick              # 3 instances, small N, short PyVRP budget
    python benchmarks/classical.py --out docs/classical.md

Discrete env: N in {50, 100, 500}, M = 4, 10 instances each, solvers from ``armait_envs.solvers.SOLVERS``.
Continuous env: 10 instances at the paper's defaults, baselines from ``armait_envs.mec_baselines.MEC_BASELINES``.
Every plan is scored by replaying it through the env.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import gymnasium as gym

import armait_envs  # noqa: F401
from armait_envs.solvers import make_solvers


def summarise(values: list[float]) -> str:
    spread = statistics.stdev(values) if len(values) > 1 else 0.0
    return f"{statistics.mean(values):.2f} ± {spread:.2f}"


def pyvrp_budget(n_devices: int, quick: bool) -> float:
    """Search seconds per instance: grows with N (HGS needs more iterations on larger instances)."""
    return 0.5 if quick else {50: 2.0, 100: 4.0}.get(n_devices, 10.0)


def discrete_table(sizes: list[int], n_instances: int, quick: bool) -> list[str]:
    lines = [
        "### armait/UavDataCollection-v0 (M = 4)",
        "",
        "| N | solver | energy (Wh) | uncollected | solve time (s) |",
        "|---|---|---|---|---|",
    ]
    for n_devices in sizes:
        env = gym.make("armait/UavDataCollection-v0", n_devices=n_devices, n_uavs=4)
        instances = [env.unwrapped.sample_instance(seed) for seed in range(n_instances)]
        for name, solver in make_solvers(pyvrp_budget(n_devices, quick)).items():
            infos = [solver.evaluate(env, instance, seed=seed) for seed, instance in enumerate(instances)]
            lines.append(
                f"| {n_devices} | {name} | {summarise([i['energy_wh'] for i in infos])} | "
                f"{summarise([float(i['uncollected']) for i in infos])} | "
                f"{summarise([i['solve_time_s'] for i in infos])} |"
            )
            print(lines[-1], flush=True)
    return lines


def continuous_table(n_instances: int) -> list[str]:
    from armait_envs.mec_baselines import MEC_BASELINES

    lines = [
        "### armait/UavMec-v0 (paper defaults: N = 100 UEs, M = 4, 60 slots)",
        "",
        "| baseline | episode UE energy (J) | offloaded tasks | solve time (s) |",
        "|---|---|---|---|",
    ]
    env = gym.make("armait/UavMec-v0")
    instances = [env.unwrapped.sample_instance(seed) for seed in range(n_instances)]
    for name, factory in MEC_BASELINES.items():
        infos = [factory().evaluate(env, instance, seed=seed) for seed, instance in enumerate(instances)]
        lines.append(
            f"| {name} | {summarise([i['episode_energy_j'] for i in infos])} | "
            f"{summarise([float(i['episode_n_offloaded']) for i in infos])} | "
            f"{summarise([i['solve_time_s'] for i in infos])} |"
        )
        print(lines[-1], flush=True)
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--instances", type=int, default=10)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--env", choices=["all", "discrete", "continuous"], default="all")
    parser.add_argument("--out", type=Path, help="also write the tables (Markdown) to this file")
    args = parser.parse_args()
    n_instances = 3 if args.quick else args.instances
    lines: list[str] = []
    if args.env in ("all", "discrete"):
        lines += discrete_table([50, 100] if args.quick else [50, 100, 500], n_instances, args.quick)
    if args.env in ("all", "continuous"):
        lines += ["", *continuous_table(n_instances)]
    print("\n".join(lines))
    if args.out:
        args.out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
