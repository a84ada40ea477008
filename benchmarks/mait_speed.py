"""Forward time and peak memory of the MAIT token encoders: one layer and a 10-layer stack, N tokens per set.

Usage::

    .venv/bin/python benchmarks/mait_speed.py            # full run (d_model 128, batch 8, N up to 8192)
    .venv/bin/python benchmarks/mait_speed.py --quick    # small subset (N 128 and 1024), about a minute
    .venv/bin/python benchmarks/mait_speed.py --tune     # adds Mamba layers with other chunk sizes

Every (configuration, N) runs in its own subprocess, so its peak memory is its own: the subprocess builds the
model and the input, runs one warm-up forward at N = 64, reads ``resource.getrusage(RUSAGE_SELF).ru_maxrss`` (the
RSS high-water mark), runs the timed forwards at N under ``torch.inference_mode``, and reads it again; the
difference is the forward's extra peak RSS (activations and workspace; ``tracemalloc`` does not see torch's
allocations). Times are the median of the timed runs, as wall-clock time and as process CPU time (all threads);
on a machine shared with other jobs the CPU time is the steadier of the two, best with ``--threads 1``.
Configurations are run one after the other for each N, so the ratios at one N are measured close together in time.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

from armait.outputs import write_json

ROOT = Path(__file__).resolve().parents[1]

# name -> (scope, build_encoder arguments); "layer" times encoder.layers[0] alone, "encoder" the whole stack.
CONFIGS: dict[str, tuple[str, dict]] = {
    "attention layer": ("layer", {"encoder": "transformer"}),
    "mamba layer": ("layer", {"encoder": "mait", "attention_ratio": 0.0}),
    "linformer layer": ("layer", {"encoder": "linformer"}),
    "performer layer": ("layer", {"encoder": "performer"}),
    "transformer x10": ("encoder", {"encoder": "transformer"}),
    "mamba x10": ("encoder", {"encoder": "mait", "attention_ratio": 0.0}),
    "mait 0.7 x10": ("encoder", {"encoder": "mait", "attention_ratio": 0.7}),
    "mait 0.3 x10": ("encoder", {"encoder": "mait", "attention_ratio": 0.3}),
    "linformer x10": ("encoder", {"encoder": "linformer"}),
    "performer x10": ("encoder", {"encoder": "performer"}),
}
TUNING = {
    f"mamba layer Q{q}": ("layer", {"encoder": "mait", "attention_ratio": 0.0, "chunk_size": q}) for q in (16, 64)
}

LAYER_SIZES = (128, 512, 1024, 2048, 8192)
ENCODER_SIZES = (128, 512, 2048, 8192)
QUICK_LAYER_SIZES, QUICK_ENCODER_SIZES = (128, 1024), (128,)


def worker(name: str, scope: str, args: dict, n_tokens: int, batch: int, d_model: int, repeats: int, threads: int):
    """Runs in the subprocess: time and measure one configuration at one N; prints a JSON line."""
    import torch

    from armait_policies.attention import TokenContext
    from armait_policies.encoders import applicable_options, build_encoder

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    args = dict(args)
    kind = args.pop("encoder")
    reach = applicable_options(kind, {"max_tokens": max(n_tokens, 64)})  # the Linformer projection covers every N
    encoder = build_encoder(
        kind, d_model=d_model, n_heads=8, n_layers=1 if scope == "layer" else 10, **reach, **args
    ).eval()  # fmt: skip

    def inputs(n: int):
        g = torch.Generator().manual_seed(n)
        return (
            torch.randn(batch, n, d_model, generator=g),
            torch.ones(batch, n, dtype=torch.bool),
            torch.rand(batch, n, 2, generator=g),
        )

    def forward(h, mask, positions):
        if scope == "layer":
            return encoder.layers[0](h, TokenContext(mask=mask, positions=positions))
        return encoder(h, mask, positions)

    with torch.inference_mode():
        forward(*inputs(64))
        batch_inputs = inputs(n_tokens)
        rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        wall, cpu = [], []
        for _ in range(repeats):
            start, start_cpu = time.perf_counter(), time.process_time()
            forward(*batch_inputs)
            wall.append(time.perf_counter() - start)
            cpu.append(time.process_time() - start_cpu)
        rss_after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    result = {"name": name, "n": n_tokens, "runs": repeats, "peak_mib": (rss_after - rss_before) / 1024.0}
    print(json.dumps({**result, "wall_ms": 1e3 * statistics.median(wall), "cpu_ms": 1e3 * statistics.median(cpu)}))


def run_config(name: str, n_tokens: int, opts: argparse.Namespace, configs: dict) -> dict:
    scope, args = configs[name]
    repeats = opts.long_repeats if n_tokens >= 8192 else opts.repeats
    cmd = [sys.executable, __file__, "--worker", json.dumps([name, scope, args, n_tokens]),
           "--batch", str(opts.batch), "--d-model", str(opts.d_model), "--repeats", str(repeats),
           "--threads", str(opts.threads)]  # fmt: skip
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"{name} at N={n_tokens} failed:\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def table(results: dict, names: list[str], sizes: tuple[int, ...], metric: str, reference: str | None = None) -> str:
    """Markdown table of one metric per configuration and, for times, each one's speed-up over ``reference``."""
    others = [n for n in names if reference is not None and n != reference]
    header = ["N", *names, *(f"{reference} / {n}" for n in others)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for n in sizes:
        cells = [f"{results[(c, n)][metric]:.1f}" for c in names]
        ratios = [f"{results[(reference, n)][metric] / results[(c, n)][metric]:.2f}x" for c in others]
        lines.append(f"| {n} | " + " | ".join(cells + ratios) + " |")
    return "\n".join(lines)


def report_targets(results: dict, sizes: tuple[int, ...], metric: str) -> None:
    mamba = {n: results[("mamba layer", n)][metric] for n in sizes}
    if 1024 in mamba and 8192 in mamba:
        growth = mamba[8192] / mamba[1024]
        print(f"- Mamba layer t(8192) / t(1024) = {growth:.2f} (target <= 10: {'met' if growth <= 10 else 'MISSED'})")
    if 8192 in mamba:
        speedup = results[("attention layer", 8192)][metric] / mamba[8192]
        print(
            f"- attention / Mamba layer at N=8192 = {speedup:.2f}x (target >= 5: {'met' if speedup >= 5 else 'MISSED'})"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="N in {128, 1024} for layers, {128} for stacks")
    parser.add_argument("--tune", action="store_true", help="also time Mamba layers with chunk sizes 16 and 64")
    parser.add_argument("--scope", choices=("all", "layer", "encoder"), default="all", help="which tables to run")
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--d-model", type=int, default=128)
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per configuration (N < 8192)")
    parser.add_argument("--long-repeats", type=int, default=3, help="timed runs per configuration at N = 8192")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--json", type=Path, help="also write the raw results here")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    opts = parser.parse_args()
    if opts.worker:
        name, scope, args, n_tokens = json.loads(opts.worker)
        worker(name, scope, args, n_tokens, opts.batch, opts.d_model, opts.repeats, opts.threads)
        return

    configs = {**CONFIGS, **(TUNING if opts.tune else {})}
    layer_names = [n for n, (scope, _) in configs.items() if scope == "layer" and opts.scope != "encoder"]
    encoder_names = [n for n, (scope, _) in configs.items() if scope == "encoder" and opts.scope != "layer"]
    layer_sizes, encoder_sizes = (
        (QUICK_LAYER_SIZES, QUICK_ENCODER_SIZES) if opts.quick else (LAYER_SIZES, ENCODER_SIZES)
    )
    results = {}
    for names, sizes in ((layer_names, layer_sizes), (encoder_names, encoder_sizes)):
        for n in sizes:
            for name in names:
                results[(name, n)] = run_config(name, n, opts, configs)
                done = results[(name, n)]
                progress = f"  {name:>20} N={n:>5}: {done['wall_ms']:9.1f} ms wall, {done['cpu_ms']:9.1f} ms CPU"
                print(progress, file=sys.stderr, flush=True)

    print(f"d_model={opts.d_model}, batch={opts.batch}, threads={opts.threads}, median of the timed runs\n")
    metrics = (("wall_ms", "wall-clock ms"), ("cpu_ms", "process CPU ms"), ("peak_mib", "extra peak RSS, MiB"))
    for title, names, sizes, reference in (
        ("One layer", layer_names, layer_sizes, "attention layer"),
        ("10-layer encoders", encoder_names, encoder_sizes, "transformer x10"),
    ):
        for metric, label in metrics if names else ():
            print(f"{title}, {label}:\n")
            print(table(results, names, sizes, metric, None if metric == "peak_mib" else reference) + "\n")
    for metric, label in metrics[:2] if layer_names else ():
        print(f"Targets ({label}):")
        report_targets(results, layer_sizes, metric)
    if opts.json:
        write_json(opts.json, [{**r, "name": k[0]} for k, r in results.items()])


if __name__ == "__main__":
    main()
