"""Per-slot accuracy of the offline mission reader on the labelled missions of ``tests/data/missions.json``.

    HAYSTACK_TELEMETRY_ENABLED=False .venv/bin/python benchmarks/mission_reader.py [--rules-only] [--set PATH]

Prints a Markdown table (right, asked, missed, wrong per slot) and lists every wrong value the reader stated with
confidence. ``--rules-only`` switches the MiniLM semantic match off.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("HAYSTACK_TELEMETRY_ENABLED", "False")

from armait_rag.reader_eval import DEFAULT_SET, load_cases, score, table  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--set", default=str(DEFAULT_SET), help="the labelled missions (JSON)")
    parser.add_argument("--rules-only", action="store_true", help="no semantic match (MiniLM not loaded)")
    args = parser.parse_args(argv)
    cases = load_cases(args.set)
    start = time.perf_counter()
    scores = score(cases, embedder=not args.rules_only)
    elapsed = time.perf_counter() - start
    print(f"{len(cases)} missions, {elapsed:.1f} s (model load included)\n")
    print(table(scores))
    wrong = [case for entry in scores.values() for case in entry.wrong_cases]
    for line in wrong:
        print("WRONG", line)
    return 1 if wrong else 0


if __name__ == "__main__":
    sys.exit(main())
