"""MAIT hybrids against the attention-only configuration at large N, after the same training on the same recipe.

    python benchmarks/hybrid.py --run attention-only=runs/hyb-dc50-a1.0/planner.pt \\
        --run mait-0.67=runs/hyb-dc50-a0.67/planner.pt --run mait-0.33=runs/hyb-dc50-a0.33/planner.pt

Each run is a planner checkpoint (``armait train-planner`` writes ``planner.pt``), optionally with a sector checkpoint
(``NAME=PLANNER.pt,SECTORS.pt``); docs/scale.md gives the training commands. Per N (200, 500, 1,000, 2,000 with
M = 4, 4, 10, 20; held-out seeds from 2^31 + 1000, the instances of
benchmarks/scale.py) and run it measures:

- quality: the mean energy of greedy decoding, of the augment search and of greedy decoding polished by local search
  (sectors of one tour each above the trained N, as the shipped planners plan these sizes; a run given a sector
  checkpoint plans the sectors' tours with that), and its gap to PyVRP's longest run in results/scale.json where that
  file has the instances, else to PyVRP 30 s;
- plan time per instance (greedy, augment);
- encoder time alone: one forward pass of the encoder over a whole instance of N devices (the encoder's cost grows
  quadratically with N in attention layers and linearly in Mamba ones), and over one sector (about 170 devices);
- peak memory of that whole-instance forward pass: a fresh process's peak resident memory during it, over its
  resident memory just before.

``--train-speed R1 R2 ...`` instead measures T-GRPO's training throughput (env steps/s) of recipe dc50-l6 at each
attention ratio, side by side in one process (median of ``--repeats`` chunks of 40,000 steps after a warm-up): equal
steps are equal wall clock when the throughputs agree.

Writes results/hybrid.json and results/hybrid.md. Torch runs on one thread.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import torch as th

from armait.evaluation import held_out_instances
from armait.outputs import write_json
from armait_envs.data_collection import UavDataCollectionEnv

RESULTS = Path(__file__).resolve().parents[1] / "results"
FLEETS = {200: 4, 500: 4, 1000: 10, 2000: 20}
#: PyVRP seconds of the references the sizes without one in results/scale.json get (cached in benchmarks/results).
REFERENCE_S = 30.0
SECTOR = 170

#: Run in a fresh process: the resident memory before one whole-instance encoding, and its peak during it (Linux:
#: writing 5 to /proc/self/clear_refs resets the peak, so the loading's own peak does not hide the encoding's).
MEMORY_PROBE = """
import json, re, sys, torch as th
th.set_num_threads(1)
from armait.checkpoints import load_planner
from stable_baselines3.common.utils import obs_as_tensor
from armait_envs.data_collection import UavDataCollectionEnv
path, n = sys.argv[1], int(sys.argv[2])
planner = load_planner(path, "greedy")
policy = planner.policy_for(n)
env = UavDataCollectionEnv(n_devices=n, n_uavs=4, max_devices=policy.observation_space["nodes"].shape[0])
obs, _ = env.reset(seed=0)
batch = obs_as_tensor({key: value[None] for key, value in obs.items()}, "cpu")
def status_kb(field):
    return int(re.search(field + r":\\s+(\\d+) kB", open("/proc/self/status").read()).group(1))
open("/proc/self/clear_refs", "w").write("5")
before = status_kb("VmRSS")
with th.inference_mode():
    policy.encode(batch)
print(json.dumps({"baseline_mb": before / 1024, "peak_mb": status_kb("VmHWM") / 1024}))
"""


def encoder_seconds(planner: Any, n: int, repeats: int = 5) -> float:
    """Median wall time of one encoder pass over one instance of ``n`` devices (the stop encodings; cache cleared)."""
    from stable_baselines3.common.utils import obs_as_tensor

    policy = planner.policy_for(n)
    slots = int(policy.observation_space["nodes"].shape[0])
    env = UavDataCollectionEnv(n_devices=n, n_uavs=4, max_devices=slots)
    obs, _ = env.reset(seed=0)
    batch = obs_as_tensor({key: value[None] for key, value in obs.items()}, "cpu")
    times = []
    with th.inference_mode():
        for _ in range(repeats + 1):
            policy.features_extractor.clear_cache()
            start = time.perf_counter()
            policy.encode(batch)
            times.append(time.perf_counter() - start)
    return statistics.median(times[1:])


def training_speed(ratios: list[float], repeats: int) -> dict[str, float]:
    """Env steps per second of T-GRPO on recipe dc50-l6 at each attention ratio (median of ``repeats`` chunks)."""
    import tempfile

    from armait.recipes import get_recipe
    from armait.training import make_model

    models = {}
    for ratio in ratios:
        recipe = get_recipe("dc50-l6").with_overrides([f"policy.attention_ratio={ratio}"])
        models[ratio] = make_model(recipe, 0, Path(tempfile.mkdtemp()))
        models[ratio].learn(20_000)  # warm-up
    speeds: dict[float, list[float]] = {ratio: [] for ratio in ratios}
    for _ in range(repeats):  # interleaved, so a change of machine load hits every ratio alike
        for ratio, model in models.items():
            start = time.perf_counter()
            model.learn(40_000, reset_num_timesteps=False)
            speeds[ratio].append(40_000 / (time.perf_counter() - start))
    return {f"{ratio:g}": statistics.median(values) for ratio, values in speeds.items()}


def reference_wh(n: int, count: int) -> tuple[str, list[float]]:
    """The reference of size ``n``: PyVRP's longest-run energies per held-out instance from results/scale.json where it
    has ``count`` of them, else PyVRP :data:`REFERENCE_S` s (M = 4, computed once and cached)."""
    from armait.evaluation import pyvrp_references

    path = RESULTS / "scale.json"
    if path.is_file():
        state = json.loads(path.read_text())
        name = f"pyvrp@{max(state['config']['ladder']):g}s"
        values = [run[name]["energy_wh"] for run in state["runs"].get(str(n), []) if name in run]
        if len(values) >= count:
            return name.replace("pyvrp@", "PyVRP "), values[:count]
    cached = pyvrp_references(n, count, REFERENCE_S, Path(__file__).resolve().parent / "results")
    return f"PyVRP {REFERENCE_S:g}s", [figures["energy_wh"] for figures in cached]


#: (search, polish) of each quality column: greedy decoding (the paper's inference), the augment search, and greedy
#: decoding polished by local search.
SEARCHES = (("greedy", False), ("augment", False), ("greedy", True))


def measure(name: str, path: Path, n: int, count: int, sectors: Path | None = None) -> dict[str, Any]:
    """One run's row at size ``n``: quality, plan time, encoder time and memory.

    :param sectors: a sector checkpoint building the sectors' tours (``load_planner(sectors=)``), if any
    """
    from armait.checkpoints import load_planner

    env = UavDataCollectionEnv(n_devices=n, n_uavs=FLEETS[n])
    instances = held_out_instances(env, count)
    row: dict[str, Any] = {"run": name, "n": n, "m": FLEETS[n], "instances": count}
    row["reference"], reference = reference_wh(n, count)
    for search, polish in SEARCHES:
        label = search + ("+ls" if polish else "")
        planner = load_planner(path, search, n_devices=n, polish=polish, sectors=sectors)
        infos = [planner.evaluate(env, instance, seed=0) for instance in instances]
        energies = [info["energy_wh"] for info in infos]
        row[f"{label}_wh"] = statistics.mean(energies)
        row[f"{label}_time_s"] = statistics.mean(info["solve_time_s"] for info in infos)
        row[f"{label}_uncollected"] = sum(info["uncollected"] for info in infos)
        row[f"{label}_gap_pct"] = statistics.mean(100 * (e / r - 1) for e, r in zip(energies, reference, strict=True))
    planner = load_planner(path, "greedy")
    row["encoder_whole_s"] = encoder_seconds(planner, n)
    row["encoder_sector_s"] = encoder_seconds(planner, SECTOR)
    probe = subprocess.run([sys.executable, "-c", MEMORY_PROBE, str(path), str(n)], capture_output=True, text=True)
    if probe.returncode == 0:
        memory = json.loads(probe.stdout.strip().splitlines()[-1])
        row["encoder_whole_peak_mb"] = memory["peak_mb"] - memory["baseline_mb"]
    else:
        row["encoder_whole_peak_mb"] = None
        print(probe.stderr[-2000:], file=sys.stderr)
    return row


def markdown(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| N | M | run | reference | greedy gap (%) | augment gap (%) | greedy+ls gap (%) "
        "| plan time greedy / augment / greedy+ls (s) | encoder, whole instance (s) | encoder, one sector (s) "
        "| encoder peak memory, whole (MB) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        gaps = " | ".join(f"{row[f'{label}_gap_pct']:+.2f}" for label in ("greedy", "augment", "greedy+ls"))
        times = " / ".join(f"{row[f'{label}_time_s']:.2f}" for label in ("greedy", "augment", "greedy+ls"))
        peak = "-" if row["encoder_whole_peak_mb"] is None else f"{row['encoder_whole_peak_mb']:.0f}"
        lines.append(
            f"| {row['n']} | {row['m']} | {row['run']} | {row['reference']} | {gaps} | {times} | "
            f"{row['encoder_whole_s']:.3f} | {row['encoder_sector_s']:.4f} | {peak} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--run",
        action="append",
        default=[],
        metavar="NAME=PLANNER.pt[,SECTORS.pt]",
        help="a planner checkpoint, optionally with a sector checkpoint building the tours of its sectors",
    )
    parser.add_argument("--train-speed", type=float, nargs="+", metavar="RATIO", help="measure training throughput")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sizes", type=int, nargs="+", default=sorted(FLEETS), choices=sorted(FLEETS))
    parser.add_argument("--instances", type=int, default=3)
    parser.add_argument("--out", type=Path, default=RESULTS / "hybrid")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    if args.train_speed:
        speeds = training_speed(args.train_speed, args.repeats)
        print(json.dumps({"steps_per_s": speeds}))
        write_json(RESULTS / "hybrid_train_speed.json", {"steps_per_s": speeds})
        return 0
    if not args.run:
        parser.error("give --run NAME=PLANNER.pt (one or more) or --train-speed")
    runs: dict[str, tuple[Path, Path | None]] = {}
    for item in args.run:
        name, sep, paths = item.partition("=")
        files = [Path(path) for path in paths.split(",")]
        if not sep or len(files) > 2 or not all(path.is_file() for path in files):
            parser.error(f"--run expects NAME=PLANNER.pt[,SECTORS.pt] with existing files, got {item!r}")
        runs[name] = (files[0], files[1] if len(files) == 2 else None)
    rows = []
    for n in args.sizes:
        for name, (path, sectors) in runs.items():
            rows.append(measure(name, path, n, args.instances, sectors))
            print(json.dumps(rows[-1]), flush=True)
    record = {"runs": {name: [str(p) for p in paths if p is not None] for name, paths in runs.items()}, "rows": rows}
    write_json(args.out.with_suffix(".json"), record)
    args.out.with_suffix(".md").write_text(markdown(rows))
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
