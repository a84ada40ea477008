"""The shipped checkpoints' learning curves, stages joined, as docs/img/pretrained_curves.png.

    python benchmarks/plot_pretrained.py

Reads the runs' ``state.json`` files kept in ``training_state/`` (copied from ``runs/<name>/state.json`` when the
runs stopped): greedy energy gap to PyVRP (5 s) on each run's 10 validation instances, against cumulative training
wall time (a stage starts at its parent's time at the snapshot it started from). Each size has its own validation
instances, so the curves of different N are not comparable point for point.
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
from matplotlib import pyplot as plt  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
STATE = ROOT / "training_state"


#: (run, the run whose snapshot started it, that snapshot's timesteps, label); a stage's curve starts at its parent's
#: wall time at the snapshot, so the x axis is the cumulative training time behind each point.
STAGES = (
    ("dc50-base", None, 0, "N = 50, stage 1 (lr 1e-3)"),
    ("dc50", "dc50-base", 6143400, "N = 50, stage 2 (lr 2e-4)"),
    ("dc50-anneal", "dc50", 5916000, "N = 50, stage 3 (2e-4 -> 1e-5, 8 groups): the former dc50.pt"),
    ("dc50-l6", None, 0, "N = 50 (1e-3 -> 1e-5): dc50.pt"),
    ("dc50-l6-anneal", "dc50-l6", 31164400, "N = 50, annealed again (1e-4 -> 1e-5, 8 groups)"),
    ("dc100-l6", "dc50-l6", 31164400, "N = 100 from dc50.pt (2e-4 -> 1e-5): dc100.pt"),
    ("dc200-l6", "dc100-l6", 15103200, "N = 200 from dc100.pt (2e-4 -> 1e-5): dc200.pt"),
    ("dc100", "dc50-base", 2872000, "N = 100 from stage 1 (lr 2e-4)"),
    ("dc100-anneal", "dc100", 6875400, "N = 100, annealed (2e-4 -> 1e-5, 8 groups): the former dc100.pt"),
    ("dc200", "dc100", 6875400, "N = 200 from N = 100 (2e-4 -> 1e-5): the former dc200.pt"),
    ("dc500", "dc200", 2021400, "N = 500 from N = 200 (1e-4 -> 1e-5)"),
)


def state(name: str) -> dict:
    return json.loads((STATE / f"{name}_state.json").read_text())


def main() -> None:
    offsets: dict[str, float] = {}
    figure, axis = plt.subplots(figsize=(9, 5))
    axis.set_prop_cycle(color=plt.cm.tab20.colors)
    for name, parent, snapshot, label in STAGES:
        if not (STATE / f"{name}_state.json").is_file():
            continue
        run = state(name)
        points = run["curve"]
        offset = 0.0
        if parent is not None:
            parent_points = state(parent)["curve"]
            offset = offsets[parent] + next(p["wall_s"] for p in parent_points if p["timesteps"] == snapshot)
        offsets[name] = offset
        depth = run["recipe"]["policy_kwargs"]["n_layers"]
        style = "-" if depth > 3 else "--"  # the shipped 6-layer runs solid, the 3-layer ones they replaced dashed
        x = [(offset + p["wall_s"]) / 60 for p in points]
        axis.plot(x, [100 * p["energy_gap"] for p in points], style, label=f"{label} [{depth} layers]")
    axis.set_xlabel("cumulative training wall time (min, 1 torch thread)")
    axis.set_ylabel("greedy energy gap to PyVRP 5 s (%)")
    axis.set_ylim(0, 100)
    axis.grid(alpha=0.3)
    axis.legend(fontsize=8)
    figure.tight_layout()
    out = ROOT / "docs" / "img" / "pretrained_curves.png"
    out.parent.mkdir(exist_ok=True)
    figure.savefig(out, dpi=110)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
