"""The shipped checkpoints' learning curves, stages joined, as docs/img/pretrained_curves.png.

    python benchmarks/plot_pretrained.py

Reads the runs' ``state.json`` files kept in ``training_state/`` (copied from ``runs/<name>/state.json`` when the
runs stopped): greedy energy gap to PyVRP (5 s) on each run's 10 validation instances, against cumulative training
wall time (a fine-tune stage starts at its snapshot's time in stage 1).
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
from matplotlib import pyplot as plt  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
STATE = ROOT / "training_state"


def curve(name: str) -> list[dict]:
    return json.loads((STATE / f"{name}_state.json").read_text())["curve"]


def main() -> None:
    base = curve("dc50-base")
    start = {p["timesteps"]: p["wall_s"] for p in base}
    figure, axis = plt.subplots(figsize=(7, 4))
    axis.plot(
        [p["wall_s"] / 60 for p in base], [100 * p["energy_gap"] for p in base], label="N = 50, stage 1 (lr 1e-3)"
    )
    for name, snapshot, label in (
        ("dc50", 6143400, "N = 50, stage 2 (lr 2e-4): dc50.pt"),
        ("dc100", 2872000, "N = 100 from stage 1 (lr 2e-4): dc100.pt"),
    ):
        points = curve(name)
        offset = start[snapshot]
        axis.plot([(offset + p["wall_s"]) / 60 for p in points], [100 * p["energy_gap"] for p in points], label=label)
    axis.set_xlabel("cumulative training wall time (min, 1 torch thread)")
    axis.set_ylabel("greedy energy gap to PyVRP 5 s (%)")
    axis.set_ylim(0, 100)
    axis.grid(alpha=0.3)
    axis.legend()
    figure.tight_layout()
    out = ROOT / "docs" / "img" / "pretrained_curves.png"
    out.parent.mkdir(exist_ok=True)
    figure.savefig(out, dpi=110)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
