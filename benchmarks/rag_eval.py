"""Agentic RAG evaluation: offline planning latency (median) and retrieval recall@5 on a labelled query set.

Retrieval is scored for the hybrid retriever the agent uses and, side by side in the same run, for its dense-only
and sparse-only channels: recall@5 (share of a query's relevant documents in the top 5), hit@1 and MRR@5.

    .venv/bin/python benchmarks/rag_eval.py --repeats 7 --threads 2
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

os.environ.setdefault("HAYSTACK_TELEMETRY_ENABLED", "False")

import torch

from armait_rag.agent import plan_mission
from armait_rag.examples import CASE_1_MEC, CASE_2_DATA_COLLECTION, PAPER_EXAMPLE
from armait_rag.knowledge_base import KnowledgeBase

DC = "case_data_collection#"
MEC = "case_mec#"
MAIT = "mait_architecture#"
TGRPO = "tgrpo_training#"
ENERGY = "uav_energy_channel#"
CONSTRAINTS = "constraints_catalogue#"
#: query -> (library, relevant document ids), written by hand from the knowledge files and cards.
QUERIES: dict[str, tuple[str, set[str]]] = {
    "What does the state of the IoT data collection task contain?": (
        "knowledge",
        {DC + "state-space-action-space-and-reward-of-the-data-collection-task"},
    ),
    "UAV storage capacity and battery limits when collecting IoT data": (
        "knowledge",
        {
            DC + "energy-and-resource-constraints-of-the-data-collection-uavs",
            CONSTRAINTS + "resource-constraints-energy-battery-and-storage",
        },
    ),
    "wireless power transfer charging of IoT devices before upload": (
        "knowledge",
        {
            DC + "system-model-of-the-iot-data-collection-scenario",
            ENERGY + "uav-propulsion-hover-and-wireless-power-transfer-energy",
        },
    ),
    "edge computing users offload tasks to UAV servers": (
        "knowledge",
        {MEC + "system-model-of-the-mobile-edge-computing-scenario"},
    ),
    "flight heading angle and distance as the action": (
        "knowledge",
        {MEC + "state-space-action-space-and-reward-of-the-mec-task"},
    ),
    "coverage radius and task deadline constraints": (
        "knowledge",
        {
            MEC + "offloading-coverage-and-quality-of-service-constraints-in-mec",
            CONSTRAINTS + "service-constraints-coverage-offloading-capacity-and-quality-of-service",
        },
    ),
    "how many encoder layers and what share of attention for 500 nodes": (
        "knowledge",
        {MAIT + "architecture-rule-attention-heavy-for-small-node-sets-mamba-heavy-for-large-ones"},
    ),
    "Mamba layers are faster than attention for long sequences": (
        "knowledge",
        {MAIT + "attention-layers-versus-mamba-layers"},
    ),
    "softmax output head with a mask matrix": ("knowledge", {MAIT + "output-heads-and-mask-matrix"}),
    "number of independent rollouts per group for discrete trajectories": (
        "knowledge",
        {TGRPO + "discrete-or-continuous-t-grpo-and-the-group-size"},
    ),
    "group-normalised advantage without a value network": (
        "knowledge",
        {TGRPO + "group-sampling-and-relative-advantage"},
    ),
    "learning rate and clip range of T-GRPO": ("knowledge", {TGRPO + "t-grpo-hyperparameters"}),
    "uplink rate of a ground user to a hovering UAV": ("knowledge", {ENERGY + "air-to-ground-channel-and-uplink-rate"}),
    "local computation energy with the effective switched capacitance": (
        "knowledge",
        {ENERGY + "offloading-and-local-computation-energy-of-user-equipments"},
    ),
    "maximum flight distance per slot and the area boundary": (
        "knowledge",
        {CONSTRAINTS + "mobility-constraints-flight-range-area-boundary-and-collisions"},
    ),
    "ask the user for missing critical parameters": (
        "knowledge",
        {"agentic_rag_workflow#task-clarification-asking-for-missing-critical-parameters"},
    ),
    "environment with MultiDiscrete stop selection and an action mask": ("tools", {"tool:armait/UavDataCollection-v0"}),
    "environment parameters for UEs, time slots and CPU cycles": ("tools", {"tool:armait/UavMec-v0"}),
    "near-optimal vehicle routing solver with hybrid genetic search": ("algorithms", {"algorithm:solver_pyvrp"}),
    "assign tasks to UAVs with the greedy matching of Algorithm 3": ("algorithms", {"algorithm:association_greedy"}),
    "critic-free grouped policy optimisation": ("algorithms", {"algorithm:tgrpo"}),
    "off-policy maximum entropy continuous control": ("algorithms", {"algorithm:sac"}),
    # Paraphrases with little word overlap with their targets.
    "how much can a drone carry before it has to fly home": (
        "knowledge",
        {
            DC + "energy-and-resource-constraints-of-the-data-collection-uavs",
            CONSTRAINTS + "resource-constraints-energy-battery-and-storage",
        },
    ),
    "which network design suits thousands of ground sensors": (
        "knowledge",
        {MAIT + "architecture-rule-attention-heavy-for-small-node-sets-mamba-heavy-for-large-ones"},
    ),
    "quadcopter power draw in forward flight": (
        "knowledge",
        {ENERGY + "uav-propulsion-hover-and-wireless-power-transfer-energy"},
    ),
    "phones out of reach of every drone compute their jobs themselves": (
        "knowledge",
        {
            MEC + "offloading-coverage-and-quality-of-service-constraints-in-mec",
            MEC + "system-model-of-the-mobile-edge-computing-scenario",
        },
    ),
    "baseline that keeps every job on the handset": (
        "algorithms",
        {"algorithm:association_local", "algorithm:solver_all_local"},
    ),
}


def _channel_search(kb: KnowledgeBase, query: str, library: str, channel: str, top_k: int) -> list[str]:
    from haystack_integrations.components.retrievers.qdrant import (
        QdrantEmbeddingRetriever,
        QdrantSparseEmbeddingRetriever,
    )

    if channel == "hybrid":
        return [d.id for d in kb.search(query, library=library, top_k=top_k)]
    dense, sparse = kb.embedders.embed_query(query)
    filters = {"field": "meta.library", "operator": "==", "value": library}
    if channel == "dense":
        retriever = QdrantEmbeddingRetriever(document_store=kb.store, top_k=top_k)
        documents = retriever.run(query_embedding=dense, filters=filters)["documents"]
    else:
        retriever = QdrantSparseEmbeddingRetriever(document_store=kb.store, top_k=top_k)
        documents = retriever.run(query_sparse_embedding=sparse, filters=filters)["documents"]
    return [d.id for d in documents]


def retrieval_scores(kb: KnowledgeBase, channel: str, top_k: int = 5) -> tuple[float, float, float]:
    """Means over the labelled queries of recall@k (|relevant ∩ top k| / |relevant|), hit@1 and the reciprocal rank
    of the first relevant document (0 when none is in the top k)."""
    recall, hit1, reciprocal = [], [], []
    for query, (library, relevant) in QUERIES.items():
        ranked = _channel_search(kb, query, library, channel, top_k)
        recall.append(len(set(ranked) & relevant) / len(relevant))
        hit1.append(float(bool(ranked) and ranked[0] in relevant))
        reciprocal.append(next((1.0 / (rank + 1) for rank, doc_id in enumerate(ranked) if doc_id in relevant), 0.0))
    return statistics.fmean(recall), statistics.fmean(hit1), statistics.fmean(reciprocal)


def _answers(questions):
    values = {"area_m": "1000", "storage_mb": "150", "battery_mah": "2550"}
    return {q.name: values[q.name] for q in questions}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7, help="planning runs per mission (median reported)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument("--qdrant-path", default=None, help="default: a fresh temporary folder")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    with tempfile.TemporaryDirectory() as scratch, KnowledgeBase(path=args.qdrant_path or scratch) as kb:
        start = time.perf_counter()
        _ = kb.embedders
        load_s = time.perf_counter() - start
        start = time.perf_counter()
        first = kb.ingest()
        ingest_s = time.perf_counter() - start
        start = time.perf_counter()
        kb.ingest()
        reingest_s = time.perf_counter() - start
        print(
            f"model load {load_s:.2f} s; ingest {len(first.written)} docs {ingest_s:.2f} s; "
            f"no-op re-ingest {reingest_s:.3f} s"
        )

        print("\n| mission | median planning latency (s) | min (s) | rounds | agent tool calls |")
        print("|---|---|---|---|---|")
        missions = {
            "Case 1 (MEC)": (CASE_1_MEC, None),
            "Case 2 (data collection)": (CASE_2_DATA_COLLECTION, None),
            "paper example + 3 answers": (PAPER_EXAMPLE, _answers),
        }
        for name, (mission, ask) in missions.items():
            plan_mission(mission, kb, ask=ask)  # warm caches (env cards, rules) outside the timing
            times = []
            for _ in range(args.repeats):
                start = time.perf_counter()
                result = plan_mission(mission, kb, ask=ask)
                times.append(time.perf_counter() - start)
            calls = sum(1 for step in result.trace["steps"] if step["step"] == "generate" and "tool" in step)
            print(
                f"| {name} | {statistics.median(times):.3f} | {min(times):.3f} | {result.trace['rounds']} | {calls} |"
            )

        print(f"\n| retriever ({len(QUERIES)} labelled queries) | recall@5 | hit@1 | MRR@5 |")
        print("|---|---|---|---|")
        for channel in ("hybrid", "dense", "sparse"):
            recall, hit1, mrr = retrieval_scores(kb, channel)
            print(f"| {channel} | {recall:.3f} | {hit1:.3f} | {mrr:.3f} |")


if __name__ == "__main__":
    main()
