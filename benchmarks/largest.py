"""The largest instance served: N = 10,000 devices and M = 100 UAVs, planned by the shipped learned planner with its
polish, timed and with its peak memory, each plan in a fresh process.

    python benchmarks/largest.py                       # N = 10,000, M = 100, 3 held-out instances, greedy + ls
    python benchmarks/largest.py --n 5000 --m 50       # another size

A child process per instance loads the planner, plans one held-out instance (seeds from 2^31 + 1000) and reports
the plan's wall time (``solve_time_s``: decomposition, decoding, polish), the whole process's wall time (start-up and
loading included) and its peak resident memory (``VmHWM``). Torch and PyVRP run on one thread. Writes
results/largest.json; docs/scale.md records the run.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

from armait.outputs import write_json

RESULTS = Path(__file__).resolve().parents[1] / "results"

#: One plan in a fresh process: its figures, its time and the process's peak memory.
CHILD = """
import json, re, sys, time
import torch as th
th.set_num_threads(1)
from armait.checkpoints import SHIPPED_SECTORS, checkpoint_for, load_planner
from armait.evaluation import held_out_instances, plan_figures
from armait_envs.data_collection import UavDataCollectionEnv
n, m, k = (int(value) for value in sys.argv[1:4])
search, polish, sectors = sys.argv[4], sys.argv[5] == "1", sys.argv[6]
env = UavDataCollectionEnv(n_devices=n, n_uavs=m)
instance = held_out_instances(env, k + 1)[k]
planner = load_planner(checkpoint_for(n), search, n_devices=n, polish=polish, sectors=sectors or SHIPPED_SECTORS)
figures = plan_figures(planner.evaluate(env, instance, seed=0))
peak = int(re.search(r"VmHWM:\\s+(\\d+) kB", open("/proc/self/status").read()).group(1))
print(json.dumps({**figures, "peak_rss_gb": peak / 2**20}))
"""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=10_000)
    parser.add_argument("--m", type=int, default=100)
    parser.add_argument("--instances", type=int, default=3)
    parser.add_argument("--search", default="greedy")
    parser.add_argument("--no-polish", action="store_true", help="the raw plan, without local search")
    parser.add_argument("--sectors", type=Path, default=None, help="a sector checkpoint (default: the shipped one)")
    parser.add_argument("--out", type=Path, default=RESULTS / "largest.json")
    args = parser.parse_args(argv)
    rows = []
    for k in range(args.instances):
        start = time.perf_counter()
        child = [str(args.n), str(args.m), str(k), args.search, "0" if args.no_polish else "1", str(args.sectors or "")]
        done = subprocess.run([sys.executable, "-c", CHILD, *child], capture_output=True, text=True, check=False)
        if done.returncode != 0:
            print(done.stderr[-3000:], file=sys.stderr)
            return 1
        rows.append({**json.loads(done.stdout.strip().splitlines()[-1]), "process_s": time.perf_counter() - start})
        print(json.dumps(rows[-1]), flush=True)
    summary = {key: statistics.median(row[key] for row in rows) for key in ("solve_time_s", "process_s", "peak_rss_gb")}
    config = {"n": args.n, "m": args.m, "search": args.search, "polish": not args.no_polish}
    write_json(args.out, {"config": {**config, "sectors": str(args.sectors or "")}, "median": summary, "rows": rows})
    print(json.dumps({"median": summary}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
