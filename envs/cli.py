"""``armait demo``: solve a default data-collection instance with every classical solver, save plots and a table."""

from __future__ import annotations

import argparse
import csv
import io
import os
import tempfile
from pathlib import Path
from typing import Any


def _atomic_write_bytes(path: Path, payload: bytes) -> None:
    """Write through a temporary file in the same folder, so an existing file is never left half-written."""
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(handle, "wb") as stream:
            stream.write(payload)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def energy_table(rows: list[dict[str, Any]]) -> str:
    """A Markdown table of the demo's per-solver results."""
    lines = ["| solver | energy (Wh) | flight (Wh) | hover (Wh) | uncollected | solve time (s) |", "|---|---|---|---|---|---|"]
    for row in rows:
        lines.append(
            f"| {row['solver']} | {row['energy_wh']:.2f} | {row['energy_flight_j'] / 3600:.2f} | "
            f"{row['energy_hover_j'] / 3600:.2f} | {row['uncollected']} | {row['solve_time_s']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def run_demo(args: argparse.Namespace) -> int:
    import gymnasium as gym

    import envs  # noqa: F401
    from envs.plotting import plot_routes
    from envs.solvers import SOLVERS, PyVrpSolver

    try:
        env = gym.make("armait/UavDataCollection-v0", n_devices=args.n_devices, n_uavs=args.n_uavs)
    except ValueError as error:
        print(f"armait demo: {error}")
        return 2
    if not args.time_limit > 0:
        print(f"armait demo: --time-limit must be > 0, got {args.time_limit}")
        return 2
    instance = env.unwrapped.sample_instance(args.seed)
    out = Path(args.out)
    rows = []
    for name, factory in SOLVERS.items():
        solver = PyVrpSolver(time_limit_s=args.time_limit) if name == "pyvrp" else factory()
        info = solver.evaluate(env, instance, seed=args.seed)
        rows.append({"solver": name, **{k: info[k] for k in ("energy_wh", "energy_j", "energy_flight_j",
                                                             "energy_hover_j", "uncollected", "solve_time_s")}})
        figure = plot_routes(instance, info["routes"],
                             title=f"{name}: {info['energy_wh']:.1f} Wh, {info['uncollected']} uncollected")
        buffer = io.BytesIO()
        figure.savefig(buffer, format="png", dpi=120)
        _atomic_write_bytes(out / f"routes_{name}.png", buffer.getvalue())
        print(f"{name:>7}: {info['energy_wh']:8.2f} Wh, uncollected {info['uncollected']}, "
              f"{info['solve_time_s']:.2f} s -> {out / f'routes_{name}.png'}")
    table = energy_table(rows)
    _atomic_write_bytes(out / "energy.md", table.encode())
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    _atomic_write_bytes(out / "energy.csv", buffer.getvalue().encode())
    print(table)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``armait demo``."""
    demo = subparsers.add_parser("demo", help="solve a default data-collection instance with the classical solvers")
    demo.add_argument("--n-devices", type=int, default=500)
    demo.add_argument("--n-uavs", type=int, default=4)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--time-limit", type=float, default=10.0, help="PyVRP search time in seconds")
    demo.add_argument("--out", default="demo_out", help="folder for routes_*.png, energy.md and energy.csv")
    demo.set_defaults(handler=run_demo)
