"""``python -m rag plan "<mission>" -o DIR`` (as ``armait plan``) and ``python -m rag ingest``."""

from __future__ import annotations

import argparse
import sys

from rag.cli import register


def _ingest(args: argparse.Namespace) -> int:
    from rag.knowledge_base import KnowledgeBase

    with KnowledgeBase(path=args.qdrant_path, url=args.qdrant_url, collection=args.collection) as kb:
        report = kb.ingest()
    print(f"wrote {len(report.written)}, unchanged {report.unchanged}, deleted {len(report.deleted)}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rag", description="ARMAIT agentic RAG task analysis")
    subparsers = parser.add_subparsers(dest="command", required=True)
    register(subparsers)
    ingest = subparsers.add_parser("ingest", help="(re)build the knowledge base; only changed documents are embedded")
    ingest.add_argument("--qdrant-path", default=None)
    ingest.add_argument("--qdrant-url", default=None)
    ingest.add_argument("--collection", default="armait_knowledge")
    ingest.set_defaults(handler=_ingest)
    args = parser.parse_args(argv)
    return int(args.handler(args))


if __name__ == "__main__":
    sys.exit(main())
