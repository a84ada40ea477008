"""``armait solve``: solve a data-collection instance with every classical solver, save route plots and a table."""

from __future__ import annotations

import argparse
import csv
import io
import os
import tempfile
from pathlib import Path
from typing import Any


def atomic_write_bytes(path: Path, payload: bytes) -> None:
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


def save_route_plot(path: Path, instance: dict[str, Any], info: dict[str, Any], name: str) -> None:
    """Save the routes of a final ``info`` as a PNG titled with the planner's name and energy."""
    from envs.plotting import plot_routes

    title = f"{name}: {info['energy_wh']:.1f} Wh, {info['uncollected']} uncollected"
    figure = plot_routes(instance, info["routes"], title=title)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=120)
    atomic_write_bytes(path, buffer.getvalue())


def energy_rows_table(rows: list[dict[str, Any]], label: str = "solver") -> str:
    """A Markdown table of per-planner energy results (keys as in the env's final ``info``)."""
    lines = [
        f"| {label} | energy (Wh) | flight (Wh) | hover (Wh) | uncollected | solve time (s) |",
        "|---|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| {row[label]} | {row['energy_wh']:.2f} | {row['energy_flight_j'] / 3600:.2f} | "
            f"{row['energy_hover_j'] / 3600:.2f} | {row['uncollected']:g} | {row['solve_time_s']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def write_energy_tables(out: Path, rows: list[dict[str, Any]], label: str = "solver") -> str:
    """Write ``energy.md`` and ``energy.csv`` into ``out``; return the Markdown table."""
    table = energy_rows_table(rows, label=label)
    atomic_write_bytes(out / "energy.md", table.encode())
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_bytes(out / "energy.csv", buffer.getvalue().encode())
    return table


def run_solve(args: argparse.Namespace) -> int:
    """Handler of ``armait solve``."""
    import gymnasium as gym

    import envs  # noqa: F401
    from envs.solvers import SOLVERS, PyVrpSolver

    if not args.time_limit > 0:
        print(f"armait solve: --time-limit must be > 0, got {args.time_limit}")
        return 2
    try:
        env = gym.make("armait/UavDataCollection-v0", n_devices=args.n_devices, n_uavs=args.n_uavs)
    except ValueError as error:
        print(f"armait solve: {error}")
        return 2
    instance = env.unwrapped.sample_instance(args.seed)
    out = Path(args.out)
    rows = []
    for name, factory in SOLVERS.items():
        solver = PyVrpSolver(time_limit_s=args.time_limit) if name == "pyvrp" else factory()
        info = solver.evaluate(env, instance, seed=args.seed)
        rows.append(
            {
                "solver": name,
                **{
                    k: info[k]
                    for k in (
                        "energy_wh",
                        "energy_j",
                        "energy_flight_j",
                        "energy_hover_j",
                        "uncollected",
                        "solve_time_s",
                    )
                },
            }
        )
        save_route_plot(out / f"routes_{name}.png", instance, info, name)
    print(write_energy_tables(out, rows))
    print(f"wrote {out}/routes_*.png, {out}/energy.md, {out}/energy.csv")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``armait solve``."""
    solve = subparsers.add_parser("solve", help="solve a data-collection instance with the classical solvers")
    solve.add_argument("--n-devices", type=int, default=500)
    solve.add_argument("--n-uavs", type=int, default=4)
    solve.add_argument("--seed", type=int, default=0)
    solve.add_argument("--time-limit", type=float, default=10.0, help="PyVRP search time in seconds")
    solve.add_argument("--out", default="solve_out", help="folder for routes_*.png, energy.md and energy.csv")
    solve.set_defaults(handler=run_solve)
