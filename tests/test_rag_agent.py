"""Knowledge base, agent (Algorithm 1), OpenAI-compatible path and the ``plan`` command, over a real local Qdrant.

The embedding model is loaded once per session and the knowledge base is ingested once into a temporary folder;
each test opens it briefly (local Qdrant locks the folder while a client holds it).
"""

from __future__ import annotations

import os

os.environ.setdefault("HAYSTACK_TELEMETRY_ENABLED", "False")

import argparse
import copy
import http.server
import json
import socket
import threading

import pytest
import yaml
from haystack import Document
from haystack.dataclasses import ChatMessage, ToolCall

from armait.outputs import MANIFEST, manifest_files
from armait.plan_cli import register
from armait_rag import planner
from armait_rag.agent import MissingParameters, PlanningError, plan_mission
from armait_rag.examples import CASE_1_MEC, CASE_2_DATA_COLLECTION, PAPER_EXAMPLE
from armait_rag.knowledge_base import KnowledgeBase, default_embedders, parse_rules
from armait_rag.llm import LLMConfig, LLMReplyError, usable_reply
from armait_rag.spec import ARCHITECTURE_FIELDS, hyperparams, verify_spec


def architecture(name):
    """The ``policy_kwargs`` of a named architecture of ``armait_policies/architectures.yml``."""
    from armait_policies.architectures import load_architecture_rules

    return load_architecture_rules().policy_kwargs(name)


def planned_architecture(spec):
    """The architecture fields of a planned spec, as ``policy_kwargs`` (unset ones left out)."""
    return spec.model.model_dump(include=set(ARCHITECTURE_FIELDS), exclude_none=True)


@pytest.fixture(scope="session")
def kb_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("qdrant")
    with KnowledgeBase(path=path, embedders=default_embedders()) as kb:
        kb.ingest()
    return path


@pytest.fixture
def kb(kb_path):
    with KnowledgeBase(path=kb_path) as knowledge_base:
        yield knowledge_base


def _plan_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(["plan", *argv])


# ------------------------------------------------------------------ knowledge base
def test_ingesting_twice_gives_the_same_collection(kb):
    before = kb.snapshot()
    report = kb.ingest()
    assert report.written == () and report.deleted == ()
    assert report.unchanged == len(before)
    assert kb.snapshot() == before
    ids = set(before)
    assert {"tool:armait/UavDataCollection-v0", "tool:armait/UavMec-v0", "algorithm:tgrpo"} <= ids
    assert any(doc_id.startswith("mait_architecture#") for doc_id in ids)


def test_ingestion_rewrites_only_changed_documents_and_deletes_stale_ones(tmp_path):
    docs = [Document(id=f"d{i}", content=f"UAV note number {i}", meta={"library": "knowledge"}) for i in range(3)]
    with KnowledgeBase(path=tmp_path, collection="tiny") as kb:
        assert kb.ingest(docs).written == ("d0", "d1", "d2")
        first = kb.snapshot()
        changed = [docs[0], Document(id="d1", content="UAV note, revised", meta={"library": "knowledge"})]
        report = kb.ingest(changed)
        assert report.written == ("d1",) and report.deleted == ("d2",) and report.unchanged == 1
        second = kb.snapshot()
    assert second["d0"] == first["d0"] and second["d1"] != first["d1"] and "d2" not in second


def test_hybrid_search_finds_the_right_sections(kb):
    ids = [d.id for d in kb.search("storage and battery constraints of IoT data collection UAVs", "knowledge")]
    assert ids[0] == "case_data_collection#energy-and-resource-constraints-of-the-data-collection-uavs"
    tools = kb.search("continuous heading and distance action for edge computing", library="tools", top_k=1)
    assert tools[0].id == "tool:armait/UavMec-v0"
    assert all(d.meta["library"] == "algorithms" for d in kb.search("route solver", library="algorithms"))
    with pytest.raises(ValueError, match="library"):
        kb.search("anything", library="web")


def test_tool_cards_come_from_env_params(kb):
    from armait_envs.data_collection import UavDataCollectionEnv

    card = next(d for d in kb.store.filter_documents() if d.id == "tool:armait/UavDataCollection-v0")
    for param in UavDataCollectionEnv.PARAMS:
        assert param.describe() in card.content
    assert "Discrete(" in card.content and "action mask" in card.content


# ------------------------------------------------------------------ Algorithm 1
def test_case_study_1_yields_the_papers_continuous_spec(kb):
    result = plan_mission(CASE_1_MEC, kb)
    spec = result.spec
    assert spec.env_id == "armait/UavMec-v0" and spec.scenario == "mec"
    assert spec.action_space.type == "continuous" and spec.model.head == "continuous_tanh"
    assert (spec.model.n_layers, spec.model.attention_ratio, spec.training.group_size) == (10, 0.7, 16)
    assert planned_architecture(spec) == architecture("mait-10-0.7")  # MEC at 200 UEs: the paper's Case 1 stack
    assert spec.env_kwargs["n_ues"] == 200 and spec.env_kwargs["n_uavs"] == 4 and spec.env_kwargs["n_slots"] == 60
    assert spec.env_kwargs["area_width"] == spec.env_kwargs["area_height"] == 400.0
    assert spec.env_kwargs["task_cycles_high"] == 2e10
    assert {c.name for c in spec.constraints} >= {
        "binary_offloading",
        "max_offloaded_tasks",
        "coverage",
        "qos_deadline",
    }
    assert "mait_architecture#architecture-rule-attention-heavy-for-small-node-sets-mamba-heavy-for-large-ones" in (
        spec.sources
    )
    assert result.trace["rounds"] == 1 and result.trace["accepted"]


def test_case_study_2_yields_the_papers_discrete_masked_spec(kb):
    spec = plan_mission(CASE_2_DATA_COLLECTION, kb).spec
    assert spec.env_id == "armait/UavDataCollection-v0"
    assert spec.action_space.type == "discrete" and spec.action_space.masked and spec.model.head == "discrete_masked"
    # Data collection at N = 500: the measured CPU-sized model, not the paper's 15 layers at 0.3 attention.
    assert (spec.model.n_layers, spec.model.attention_ratio, spec.training.group_size) == (6, 1.0, 50)
    assert planned_architecture(spec) == architecture("mait-cpu-6")
    assert (spec.model.n_decoder_layers, spec.model.extractor_kwargs.node_state) == (1, "mask")
    assert spec.model.encoding == "cached" and spec.model.static_node_features == 3
    assert spec.env_kwargs == {
        "n_uavs": 4,
        "n_devices": 500,
        "area_m": 1000.0,
        "storage_mb": 150.0,
        "battery_mah": 2550.0,
        "speed_mps": 10.0,
        "height_m": 20.0,
        "data_mb_low": 0.2,
        "data_mb_high": 1.5,
    }
    assert {c.name for c in spec.constraints} >= {"battery_energy", "storage_capacity"}
    assert spec.training.n_envs % spec.training.group_size == 0
    assert spec.training.n_steps >= 500 + 4  # one episode takes at most n_devices + n_uavs steps


def test_paper_example_asks_for_missing_parameters(kb):
    with pytest.raises(MissingParameters) as raised:
        plan_mission(PAPER_EXAMPLE, kb)
    assert [q.name for q in raised.value.questions] == ["area_m", "storage_mb", "battery_mah"]

    asked = []

    def ask(questions):
        asked.extend(q.name for q in questions)
        return {"area_m": "1000", "storage_mb": "150", "battery_mah": "2550"}

    spec = plan_mission(PAPER_EXAMPLE, kb, ask=ask).spec
    assert asked == ["area_m", "storage_mb", "battery_mah"]
    assert spec.env_kwargs["n_uavs"] == 10 and spec.env_kwargs["n_devices"] == 100
    # Data collection at 100 devices: the measured 6-layer CPU-sized model; discrete routing: G = 50.
    assert (spec.model.n_layers, spec.model.attention_ratio, spec.training.group_size) == (6, 1.0, 50)
    assert planned_architecture(spec) == architecture("mait-cpu-6")


def test_verification_failure_triggers_another_round(kb, monkeypatch):
    real_draft = planner.draft_spec
    calls = []

    def draft_without_resources(session):
        draft = real_draft(session)
        calls.append(session.round)
        if len(calls) == 1:  # the first draft forgets the resource constraints (the paper's own example)
            draft["constraints"] = [
                c for c in draft["constraints"] if c["env_param"] not in ("battery_mah", "storage_mb")
            ]
        return draft

    monkeypatch.setattr(planner, "draft_spec", draft_without_resources)
    result = plan_mission(CASE_2_DATA_COLLECTION, kb)
    trace = result.trace
    assert calls == [1, 2] and trace["rounds"] == 2
    assert {f["code"] for f in trace["findings"][0]} == {"constraint"}
    assert any("battery energy constraint" in q for q in trace["rewritten_queries"])
    assert any(s["round"] == 2 for s in trace["retrieved_ids"])
    assert {c.name for c in result.spec.constraints} >= {"battery_energy", "storage_capacity"}


def test_verifier_names_each_problem(kb):
    good = plan_mission(CASE_2_DATA_COLLECTION, kb).spec.model_dump(mode="json")
    rules = kb.rules()
    assert verify_spec(good, rules)[1] == []
    cases = {
        "env_param": lambda s: s["env_kwargs"].update(battery_mah=-5.0),
        "architecture": lambda s: s["model"].update(n_layers=3),
        "head": lambda s: s["model"].update(head="continuous_tanh"),
        "schema": lambda s: s["model"].update(n_heads=7),
    }
    for code, mutate in cases.items():
        bad = copy.deepcopy(good)
        mutate(bad)
        codes = {finding.code for finding in verify_spec(bad, rules)[1]}
        assert code in codes, (code, codes)
    unknown = copy.deepcopy(good)
    unknown["env_kwargs"]["wings"] = 2
    assert any("wings" in f.message for f in verify_spec(unknown, rules)[1])


def test_verifier_refuses_the_papers_stack_for_data_collection(kb):
    """15 layers at 0.3 attention, what train.py's config used to build for Case 2, is not the rule any more."""
    good = plan_mission(CASE_2_DATA_COLLECTION, kb).spec.model_dump(mode="json")
    old = copy.deepcopy(good)
    old["model"].update(n_layers=15, attention_ratio=0.3, n_decoder_layers=None, extractor_kwargs=None)
    findings = [f for f in verify_spec(old, kb.rules())[1] if f.code == "architecture"]
    assert len(findings) == 1 and findings[0].blocking
    message = findings[0].message
    assert "model.n_layers=15 (rule: 6)" in message and "model.attention_ratio=0.3 (rule: 1.0)" in message
    assert "model.n_decoder_layers=None (rule: 1)" in message and "the rule for 500 nodes of data_collection" in message
    assert "mait-cpu-6 (measured:" in message
    per_step = copy.deepcopy(good)
    per_step["model"]["encoding"] = "per_step"  # node_state "mask" reads the cached per-instance encodings
    (finding,) = verify_spec(per_step, kb.rules())[1]
    assert finding.code == "schema" and "node_state='mask' needs encoding='cached'" in finding.message


def test_hyperparams_are_literal_and_round_trip(kb, tmp_path):
    from armait.zoo.hyperparams import check_literal, load_hyperparams

    spec = plan_mission(CASE_1_MEC, kb).spec
    config = hyperparams(spec)
    check_literal(config)
    path = tmp_path / "hyperparams.yml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    assert load_hyperparams(path) == config == yaml.safe_load(path.read_text())
    section = config["armait/UavMec-v0"]
    assert section["policy"] == "MaitPolicy" and section["group_size"] == 16
    assert isinstance(section["learning_rate"], float) and isinstance(section["env_kwargs"]["task_cycles_high"], float)
    assert section["policy_kwargs"]["n_layers"] == 10 and section["policy_kwargs"]["attention_ratio"] == 0.7


# ------------------------------------------------------------------ OpenAI-compatible endpoint
class _FakeOpenAI:
    """A scripted OpenAI-compatible ``/v1/chat/completions`` server on 127.0.0.1."""

    def __init__(self, replies):
        self.replies, self.requests = list(replies), []
        fake = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_POST(self):  # noqa: N802 - http.server's naming
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                fake.requests.append((self.path, body))
                message = fake.replies.pop(0) if fake.replies else {"role": "assistant", "content": "done"}
                payload = json.dumps(
                    {
                        "id": f"chatcmpl-{len(fake.requests)}",
                        "object": "chat.completion",
                        "created": 0,
                        "model": body["model"],
                        "choices": [
                            {
                                "index": 0,
                                "message": message,
                                "finish_reason": "tool_calls" if message.get("tool_calls") else "stop",
                            }
                        ],
                        "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2},
                    }
                ).encode()
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(payload)))
                self.end_headers()
                self.wfile.write(payload)

            def log_message(self, *args):
                pass

        self.server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    @property
    def url(self):
        return f"http://127.0.0.1:{self.server.server_address[1]}/v1"

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.server.shutdown()
        self.server.server_close()


def _tool_message(call_id, name, arguments):
    raw = arguments if isinstance(arguments, str) else json.dumps(arguments)
    return {
        "role": "assistant",
        "content": None,
        "tool_calls": [{"id": call_id, "type": "function", "function": {"name": name, "arguments": raw}}],
    }


def test_llm_tool_calls_drive_the_agent_and_get_verification_feedback(kb):
    good = plan_mission(CASE_2_DATA_COLLECTION, kb).spec.model_dump(mode="json")
    good["training"]["learning_rate"] = 0.001  # the LLM's own choice, which must survive into the result
    bad = copy.deepcopy(good)
    bad["model"]["n_layers"] = 4
    script = [
        _tool_message("c1", "search_knowledge", {"query": "storage and battery constraints", "library": "knowledge"}),
        _tool_message("c2", "submit_spec", {"spec": bad}),
        _tool_message("c3", "submit_spec", {"spec": good}),
    ]
    with _FakeOpenAI(script) as server:
        result = plan_mission(CASE_2_DATA_COLLECTION, kb, llm=LLMConfig(url=server.url, model="fake-r1"))
    assert result.spec.training.learning_rate == 0.001
    assert result.trace["rounds"] == 2 and result.trace["findings"][0][0]["code"] == "architecture"
    steps = result.trace["steps"]
    assert not any(s["step"] == "llm_failure" for s in steps)
    assert [s.get("generator") for s in steps if s["step"] == "generate"] == ["llm:fake-r1"] * 3
    path, first = server.requests[0]
    assert path == "/v1/chat/completions" and first["model"] == "fake-r1"
    assert {tool["function"]["name"] for tool in first["tools"]} == {
        "search_knowledge",
        "list_tools",
        "ask_user",
        "submit_spec",
    }
    third = server.requests[2][1]["messages"]  # the rejection reached the LLM as a tool result
    assert any(m["role"] == "tool" and "self-verification" in m["content"] for m in third)


def test_malformed_tool_arguments_fall_back_to_the_offline_planner(kb):
    with _FakeOpenAI([_tool_message("c1", "submit_spec", '{"spec": {not json')]) as server:
        result = plan_mission(CASE_1_MEC, kb, llm=LLMConfig(url=server.url, model="fake"))
    failures = [s for s in result.trace["steps"] if s["step"] == "llm_failure"]
    assert len(failures) == 1 and "not valid JSON" in failures[0]["error"]
    assert len(server.requests) == 1  # not retried within the run
    assert (result.spec.model.n_layers, result.spec.training.group_size) == (10, 16)


def test_dead_endpoint_falls_back_to_the_offline_planner(kb):
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    result = plan_mission(CASE_1_MEC, kb, llm=LLMConfig(url=f"http://127.0.0.1:{port}/v1", model="m", timeout_s=5))
    failures = [s for s in result.trace["steps"] if s["step"] == "llm_failure"]
    assert failures and "Connection" in failures[0]["error"]
    assert result.spec.env_id == "armait/UavMec-v0"


def test_reply_guard():
    tools = {"search_knowledge", "submit_spec"}
    text_spec = usable_reply(ChatMessage.from_assistant(text='Here it is: {"scenario": "mec"} done'), tools)
    assert text_spec.tool_calls[0].tool_name == "submit_spec"
    assert text_spec.tool_calls[0].arguments == {"spec": {"scenario": "mec"}}
    with pytest.raises(LLMReplyError, match="unknown tool"):
        usable_reply(ChatMessage.from_assistant(tool_calls=[ToolCall("rm_rf", {}, id="x")]), tools)
    with pytest.raises(LLMReplyError, match="neither"):
        usable_reply(ChatMessage.from_assistant(text="I think 10 layers."), tools)
    with pytest.raises(ValueError, match="http"):
        LLMConfig(url="ftp://x", model="m")


# ------------------------------------------------------------------ the plan command
def test_plan_command_writes_the_three_files(kb_path, tmp_path):
    out = tmp_path / "plan"
    args = _plan_args(CASE_2_DATA_COLLECTION, "-o", str(out), "--qdrant-path", str(kb_path), "--non-interactive")
    assert args.handler(args) == 0
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST, "hyperparams.yml", "spec.yaml", "trace.json"]
    config = yaml.safe_load((out / "hyperparams.yml").read_text())
    policy_kwargs = config["armait/UavDataCollection-v0"]["policy_kwargs"]
    assert {key: policy_kwargs[key] for key in architecture("mait-cpu-6")} == architecture("mait-cpu-6")
    assert (policy_kwargs["n_layers"], policy_kwargs["static_node_features"]) == (6, 3)
    assert yaml.safe_load((out / "spec.yaml").read_text())["model"]["attention_ratio"] == 1.0
    trace = json.loads((out / "trace.json").read_text())
    assert trace["rewritten_queries"] and trace["retrieved_ids"] and trace["steps"][0]["step"] == "receive"
    assert args.handler(args) == 2  # would overwrite without --force


def test_plan_force_overwrites_only_its_own_files(kb_path, tmp_path, capsys):
    out = tmp_path / "plan"
    out.mkdir()
    (out / "spec.yaml").write_text("mine: true\n")  # the user's own spec.yaml, not a plan's
    (out / "notes.md").write_text("notes")
    argv = (CASE_2_DATA_COLLECTION, "-o", str(out), "--qdrant-path", str(kb_path), "--non-interactive", "--force")
    args = _plan_args(*argv)
    assert args.handler(args) == 2
    assert "'spec.yaml'" in capsys.readouterr().err and (out / "spec.yaml").read_text() == "mine: true\n"
    (out / "spec.yaml").unlink()
    assert args.handler(args) == 0  # no clash: the plan is written beside notes.md
    first = (out / "spec.yaml").read_text()
    (out / "spec.yaml").write_text("edited by the plan's user\n")
    assert args.handler(args) == 0  # a file of an earlier plan is armait's, so --force overwrites it
    assert (out / "spec.yaml").read_text() == first and (out / "notes.md").read_text() == "notes"
    assert manifest_files(out) == {"spec.yaml", "hyperparams.yml", "trace.json"}


def test_plan_command_non_interactive_lists_missing_parameters(kb_path, tmp_path, capsys):
    out = tmp_path / "plan"
    args = _plan_args(PAPER_EXAMPLE, "-o", str(out), "--qdrant-path", str(kb_path), "--non-interactive")
    assert args.handler(args) == 2
    err = capsys.readouterr().err
    assert "area_m" in err and "storage_mb" in err and "battery_mah" in err and "--set" in err
    assert not out.exists()
    args = _plan_args(
        PAPER_EXAMPLE,
        "-o",
        str(out),
        "--qdrant-path",
        str(kb_path),
        "--non-interactive",
        "--set",
        "area_m=800",
        "--set",
        "storage_mb=200",
        "--set",
        "battery_mah=3000",
    )
    assert args.handler(args) == 0
    assert yaml.safe_load((out / "spec.yaml").read_text())["env_kwargs"]["area_m"] == 800.0


def test_plan_command_prompts_interactively(kb_path, tmp_path, monkeypatch):
    answers = iter(["a lot", "1000", "-3", "150", "2550"])  # two invalid answers are asked again
    prompts = []
    monkeypatch.setattr("builtins.input", lambda prompt: prompts.append(prompt) or next(answers))
    out = tmp_path / "plan"
    args = _plan_args(PAPER_EXAMPLE, "-o", str(out), "--qdrant-path", str(kb_path))
    assert args.handler(args) == 0
    assert len(prompts) == 5 and prompts[0].startswith("area_m")
    spec = yaml.safe_load((out / "spec.yaml").read_text())
    assert spec["env_kwargs"] == {
        "n_uavs": 10,
        "n_devices": 100,
        "area_m": 1000.0,
        "storage_mb": 150.0,
        "battery_mah": 2550.0,
    }


@pytest.mark.parametrize(
    ("mission", "message"),
    [("", "empty"), ("qwe!! 12 ## 77 %%", "task description"), ("UAV " * (1 << 18), "characters long")],
)
def test_plan_command_refuses_bad_missions(kb_path, tmp_path, capsys, mission, message):
    out = tmp_path / "plan"
    args = _plan_args(mission, "-o", str(out), "--qdrant-path", str(kb_path), "--non-interactive")
    assert args.handler(args) == 2
    assert message in capsys.readouterr().err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_plan_command_refuses_out_of_range_values(kb_path, tmp_path, capsys):
    mission = CASE_2_DATA_COLLECTION.replace("2550 mAh", "0 mAh")
    args = _plan_args(mission, "-o", str(tmp_path / "plan"), "--qdrant-path", str(kb_path), "--non-interactive")
    assert args.handler(args) == 2
    err = capsys.readouterr().err
    assert "battery_mah" in err and "'0' is zero" in err  # asked, never replaced by a default


def test_knowledge_files_cite_sources_and_hold_valid_rules():
    from armait_rag.knowledge_base import markdown_documents

    documents = markdown_documents()
    assert all(doc.meta["sources"] for doc in documents)
    kinds = {rule["kind"] for doc in documents for rule in parse_rules(doc.content)}
    assert kinds == {
        "scenario",
        "spaces",
        "constraints",
        "architecture",
        "heads",
        "training",
        "hyperparameters",
        "policy_defaults",
    }


# ------------------------------------------------------------------ issue 13: bounds, hostile input, messages
def test_set_count_above_its_bound_exits_2_before_anything_is_loaded(tmp_path, capsys):
    qdrant = tmp_path / "never-opened"
    out = tmp_path / "plan"
    args = _plan_args(CASE_2_DATA_COLLECTION, "-o", str(out), "--qdrant-path", str(qdrant), "--set", "max_devices=1e12")
    assert args.handler(args) == 2  # before: "Unable to allocate 3.64 TiB" after a planning run
    err = capsys.readouterr().err
    assert "max_devices" in err and "upper bound 5000" in err
    assert not qdrant.exists() and not out.exists()


def test_huge_device_count_in_the_mission_is_refused_without_building_the_env(kb_path, tmp_path, capsys):
    mission = CASE_2_DATA_COLLECTION.replace("500 IoT Devices", "1000000000 IoT devices")
    args = _plan_args(mission, "-o", str(tmp_path / "plan"), "--qdrant-path", str(kb_path), "--non-interactive")
    assert args.handler(args) == 2  # before: grew to 23 GB and was killed
    err = capsys.readouterr().err
    assert "n_devices" in err and "5000" in err
    assert list(tmp_path.iterdir()) == []


def test_conflicting_and_negative_values_exit_2_naming_them(kb_path, tmp_path, capsys):
    mission = (
        "Dispatch 3 UAVs to collect data from 50 IoT devices in a 1000 x 1000 m area, storage -150 MB, "
        "2550 mAh battery; the 5 UAVs minimise energy"
    )
    args = _plan_args(mission, "-o", str(tmp_path / "plan"), "--qdrant-path", str(kb_path), "--non-interactive")
    assert args.handler(args) == 2
    err = capsys.readouterr().err
    assert "'3 UAVs'" in err and "'5 UAVs'" in err and "'-150' is negative" in err
    assert "--set n_uavs=VALUE" in err and "--set storage_mb=VALUE" in err
    args = _plan_args(
        mission,
        *("-o", str(tmp_path / "plan"), "--qdrant-path", str(kb_path), "--non-interactive"),
        *("--set", "n_uavs=3", "--set", "storage_mb=150"),
    )
    assert args.handler(args) == 0  # --set answers the questions
    assert yaml.safe_load((tmp_path / "plan" / "spec.yaml").read_text())["env_kwargs"]["n_uavs"] == 3


def test_set_objective_works_when_the_mission_states_it(kb_path, tmp_path):
    out = tmp_path / "plan"
    args = _plan_args(
        CASE_2_DATA_COLLECTION,
        "-o",
        str(out),
        "--qdrant-path",
        str(kb_path),
        "--non-interactive",
        "--set",
        "objective=energy",
        "--set",
        "scenario=data_collection",
    )
    assert args.handler(args) == 0  # before: "unknown parameter(s) ['objective']"


def test_trace_lists_every_value_with_its_words_and_folders_get_the_umask_mode(kb_path, tmp_path):
    out = tmp_path / "plan"
    args = _plan_args(CASE_2_DATA_COLLECTION, "-o", str(out), "--qdrant-path", str(kb_path), "--non-interactive")
    assert args.handler(args) == 0
    umask = os.umask(0)
    os.umask(umask)
    assert out.stat().st_mode & 0o777 == 0o777 & ~umask  # before: 0700 (mkdtemp)
    trace = json.loads((out / "trace.json").read_text())
    read = next(step for step in trace["steps"] if step["step"] == "read")
    words = {item["env_param"]: item["words"] for item in read["values"]}
    assert words["n_devices"] == "500 IoT Devices" and words["storage_mb"] == "150 MB"
    assert words["area_m"] == "1000 × 1000 meters" and words["battery_mah"] == "2550 mAh"
    assert set(words) == set(yaml.safe_load((out / "spec.yaml").read_text())["env_kwargs"])


def test_battery_in_wh_becomes_the_same_energy_in_mah(kb):
    mission = (
        "Use 4 drones with a 28.305 Wh battery and 150 MB storage to collect data from 100 sensors in a 1 km by "
        "1 km field; minimise energy."
    )
    spec = plan_mission(mission, kb).spec
    assert spec.env_kwargs["battery_mah"] == pytest.approx(2550.0)  # at the env's 11.1 V


@pytest.mark.parametrize(
    ("field", "value"), [("n_envs", 8_000_000), ("n_timesteps", 10**15), ("batch_size", 10**9), ("n_epochs", 10**5)]
)
def test_planned_training_sizes_have_bounds(kb, field, value):
    good = plan_mission(CASE_1_MEC, kb).spec.model_dump(mode="json")
    bad = copy.deepcopy(good)
    bad["training"][field] = value
    if field == "n_envs":
        bad["training"]["group_size"] = 4  # a multiple, so only the bound can fail
    spec, findings = verify_spec(bad, kb.rules())
    assert spec is None and any(
        f"training.{field}" in f.message and "less than or equal" in f.message for f in findings
    )


def test_env_counts_are_refused_before_the_env_is_built(kb):
    good = plan_mission(CASE_2_DATA_COLLECTION, kb).spec.model_dump(mode="json")
    bad = copy.deepcopy(good)
    bad["env_kwargs"]["max_devices"] = 10**12  # building the env would try to allocate terabytes
    spec, findings = verify_spec(bad, kb.rules())
    assert spec is None and "max_devices" in findings[0].message and "upper bound" in findings[0].message


def test_max_rounds_holds_whatever_the_llm_does(kb):
    good = plan_mission(CASE_2_DATA_COLLECTION, kb).spec.model_dump(mode="json")
    bad = copy.deepcopy(good)
    bad["model"]["n_layers"] = 4
    script = [_tool_message(f"c{i}", "submit_spec", {"spec": bad}) for i in range(40)]
    with _FakeOpenAI(script) as server, pytest.raises(PlanningError, match="3 round"):
        plan_mission(CASE_2_DATA_COLLECTION, kb, llm=LLMConfig(url=server.url, model="stubborn"), max_rounds=3)
    assert len(server.requests) == 3  # before: 40 submissions


def test_bad_qdrant_url_and_unwritable_output_fail_before_planning(tmp_path, capsys):
    qdrant = tmp_path / "never-opened"
    base = (CASE_2_DATA_COLLECTION, "--qdrant-path", str(qdrant), "--non-interactive")
    args = _plan_args(*base, "-o", str(tmp_path / "plan"), "--qdrant-url", "notaurl")
    assert args.handler(args) == 2 and "--qdrant-url must start with http" in capsys.readouterr().err
    args = _plan_args(*base, "-o", str(tmp_path / "plan"), "--qdrant-url", "http://:6333")
    assert args.handler(args) == 2 and "no host name" in capsys.readouterr().err
    args = _plan_args(*base, "-o", str(tmp_path / "plan"), "--collection", "bad name")
    assert args.handler(args) == 2 and "--collection must be" in capsys.readouterr().err  # before: a traceback
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    args = _plan_args(*base, "-o", str(blocker / "plan"))
    assert args.handler(args) == 2 and "is a file" in capsys.readouterr().err
    if os.path.isdir("/proc"):
        args = _plan_args(*base, "-o", "/proc/armait-plan-test")
        assert args.handler(args) == 2 and "not writable" in capsys.readouterr().err
    assert not qdrant.exists()


def test_unreachable_qdrant_server_is_a_message_not_a_traceback(tmp_path, capsys):
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    url = f"http://user:secret@127.0.0.1:{port}"
    args = _plan_args(CASE_2_DATA_COLLECTION, "-o", str(tmp_path / "plan"), "--qdrant-url", url, "--non-interactive")
    assert args.handler(args) == 1
    err = capsys.readouterr().err
    assert "cannot use the Qdrant server at http://user:***@127.0.0.1" in err and "secret" not in err
    assert not (tmp_path / "plan").exists()


# ------------------------------------------------------------------ issue 26: --set against the mission, contradictions
@pytest.mark.parametrize(
    ("option", "words"),
    [
        ("n_uavs=6", "--set n_uavs=6 contradicts the mission's '4 UAVs' (n_uavs=4)"),
        ("scenario=mec", "--set scenario=mec"),
    ],
)
def test_a_set_that_contradicts_the_mission_is_refused(kb_path, tmp_path, capsys, option, words):
    out = tmp_path / "plan"
    args = _plan_args(
        CASE_2_DATA_COLLECTION, "-o", str(out), "--qdrant-path", str(kb_path), "--non-interactive", "--set", option
    )
    assert args.handler(args) == 2  # before: planned 6 UAVs while spec.yaml's mission said 4
    err = capsys.readouterr().err
    assert err.startswith("armait plan: error: ") and words in err and "contradicts" in err
    assert not out.exists()


def test_a_device_holding_more_than_a_uav_stores_is_refused(kb_path, tmp_path, capsys):
    mission = (
        "Dispatch 4 UAVs to collect data from 50 IoT devices in a 1000 x 1000 m area; each device holds 500 MB of "
        "data, UAV storage is 200 MB, 2550 mAh battery, minimise energy"
    )
    args = _plan_args(mission, "-o", str(tmp_path / "plan"), "--qdrant-path", str(kb_path), "--non-interactive")
    assert args.handler(args) == 2  # before: exit 0, the 500 MB dropped with a note in trace.json only
    err = capsys.readouterr().err
    assert "contradicts itself" in err and "500 MB of data" in err and "200 MB" in err
    assert not (tmp_path / "plan").exists()


def test_what_the_reader_did_not_take_as_written_is_printed(kb_path, tmp_path, capsys):
    mission = (
        "Dispatch 4 UAVs to collect 80% of the data from 50 IoT devices in a 500 m x 0.3 km area, 150 MB storage "
        "per UAV, 2550 mAh battery, minimising total energy consumption"
    )
    args = _plan_args(mission, "-o", str(tmp_path / "plan"), "--qdrant-path", str(kb_path), "--non-interactive")
    assert args.handler(args) == 0
    out = capsys.readouterr().out  # before: both only in trace.json
    assert "note: area is 500 x 300 m; a square-area env uses the larger side 500 m" in out
    assert "note: '80%' is not used" in out


def test_an_empty_output_name_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = _plan_args(CASE_2_DATA_COLLECTION, "-o", "", "--qdrant-path", str(tmp_path / "never-opened"))
    assert args.handler(args) == 2  # before: the plan went into the current folder
    assert "armait plan: error: -o/--output is empty" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ issue 39 item 9: a way forward for missing values
MISSING_STORAGE_AND_BATTERY = (
    "Dispatch 4 UAVs to collect data from 100 IoT devices in a 1000 x 1000 m area, minimising energy"
)


def test_the_refusal_names_the_words_the_sets_and_the_paper_defaults(kb_path, tmp_path, capsys):
    out = tmp_path / "plan"
    base = ("-o", str(out), "--qdrant-path", str(kb_path), "--non-interactive")
    args = _plan_args(MISSING_STORAGE_AND_BATTERY, *base)
    assert args.handler(args) == 2 and not out.exists()
    err = capsys.readouterr().err
    # before: the parameters and their defaults, but not how to accept them or state others
    assert err.startswith("armait plan: error: missing critical parameter(s) ['storage_mb', 'battery_mah']")
    assert 'add to the mission: "150 MB storage", "2550 mAh battery"' in err
    assert "or supply them with --set storage_mb=VALUE --set battery_mah=VALUE" in err
    assert "or pass --paper-defaults to take the paper's values (storage_mb=150, battery_mah=2550)" in err
    args = _plan_args(f"{MISSING_STORAGE_AND_BATTERY}, 150 MB storage, 2550 mAh battery", *base)
    assert args.handler(args) == 0  # the words it offers are words the reader reads
    spec = yaml.safe_load((out / "spec.yaml").read_text())
    assert (spec["env_kwargs"]["storage_mb"], spec["env_kwargs"]["battery_mah"]) == (150.0, 2550.0)
    assert spec["paper_defaults"] == {}


def test_paper_defaults_are_taken_and_recorded(kb_path, tmp_path, capsys):
    out = tmp_path / "plan"
    argv = ("-o", str(out), "--qdrant-path", str(kb_path), "--non-interactive", "--paper-defaults")
    args = _plan_args(MISSING_STORAGE_AND_BATTERY, *argv)
    assert args.handler(args) == 0
    spec = yaml.safe_load((out / "spec.yaml").read_text())
    assert spec["paper_defaults"] == {"storage_mb": 150.0, "battery_mah": 2550.0}
    assert spec["env_kwargs"] == {"n_uavs": 4, "n_devices": 100, "area_m": 1000.0, **spec["paper_defaults"]}
    trace = json.loads((out / "trace.json").read_text())
    assert trace["paper_defaults"] == spec["paper_defaults"]
    read = next(step for step in trace["steps"] if step["step"] == "read")
    assert {item["env_param"]: item["words"] for item in read["values"]}["battery_mah"] == "--paper-defaults"
    stdout = capsys.readouterr().out
    assert "note: storage_mb = 150 MB: the mission does not state it; the paper's value, taken by --paper-defaults" in (
        stdout
    )
    assert "note: battery_mah = 2550 mAh:" in stdout


def test_set_wins_over_the_paper_defaults_and_an_unclear_value_is_still_asked(kb_path, tmp_path, capsys):
    out = tmp_path / "plan"
    base = ("-o", str(out), "--qdrant-path", str(kb_path), "--non-interactive", "--paper-defaults")
    args = _plan_args(MISSING_STORAGE_AND_BATTERY, *base, "--set", "storage_mb=200")
    assert args.handler(args) == 0
    spec = yaml.safe_load((out / "spec.yaml").read_text())
    assert spec["env_kwargs"]["storage_mb"] == 200.0 and spec["paper_defaults"] == {"battery_mah": 2550.0}
    capsys.readouterr()
    unclear = MISSING_STORAGE_AND_BATTERY.replace("4 UAVs", "3 UAVs") + "; the 5 UAVs fly at 10 m/s"
    args = _plan_args(unclear, *base, "--force")
    assert args.handler(args) == 2  # a value the mission states twice is not the paper's to choose
    err = capsys.readouterr().err
    assert "unclear or not stated: ['n_uavs']" in err and "'3 UAVs'" in err and "'5 UAVs'" in err


def test_input_ending_while_asked_gives_the_way_forward(kb_path, tmp_path, capsys, monkeypatch):
    def ended(prompt):
        raise EOFError

    monkeypatch.setattr("builtins.input", ended)
    args = _plan_args(MISSING_STORAGE_AND_BATTERY, "-o", str(tmp_path / "plan"), "--qdrant-path", str(kb_path))
    assert args.handler(args) == 2
    err = capsys.readouterr().err  # before: "no answer for storage_mb: input ended", and no way forward
    assert "(input ended before storage_mb was answered)" in err and "--paper-defaults" in err


# ------------------------------------------------------------------ issue 39 item 11: a deadline for the LLM
class _TrickleServer:
    """An OpenAI-compatible endpoint that sends its headers, then one byte every 0.2 s and never the reply."""

    def __init__(self):
        self.stop = threading.Event()
        stop = self.stop

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_POST(self):  # noqa: N802 - http.server's naming
                self.rfile.read(int(self.headers["Content-Length"]))
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", "100000")
                self.end_headers()
                try:
                    for _ in range(150):  # 30 s at most: the old code waited all of it, then failed otherwise
                        if stop.wait(0.2):
                            return
                        self.wfile.write(b" ")
                        self.wfile.flush()
                except OSError:
                    pass  # the client gave up

            def log_message(self, *args):
                pass

        self.server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    @property
    def url(self):
        return f"http://127.0.0.1:{self.server.server_address[1]}/v1"

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.server.shutdown()
        self.server.server_close()


def test_a_trickling_endpoint_meets_the_deadline(capsys):
    import time

    from armait_rag.llm import GuardedChatGenerator
    from armait_rag.mission import StructuredQuery
    from armait_rag.session import Session

    session = Session(StructuredQuery(mission="m"), "m", "mec", "armait/UavMec-v0", {}, [])
    with _TrickleServer() as server:
        generator = GuardedChatGenerator(LLMConfig(url=server.url, model="slow", timeout_s=1.0), session)
        start = time.monotonic()
        with pytest.raises(LLMReplyError, match=r"no complete reply within 1 s"):
            generator.run(messages=[ChatMessage.from_user("plan")])
        assert time.monotonic() - start < 20  # a hang bound: before, it waited for the whole trickle (30 s)
    (failure,) = [step for step in session.trace if step["step"] == "llm_failure"]
    assert "--llm-timeout deadline" in failure["error"] and failure["fallback"] == "the offline planner"
    assert "the offline planner takes over" in capsys.readouterr().err


def test_plan_falls_back_to_the_offline_planner_past_the_llm_deadline(kb_path, tmp_path, capsys):
    out = tmp_path / "plan"
    with _TrickleServer() as server:
        args = _plan_args(
            CASE_1_MEC,
            *("-o", str(out), "--qdrant-path", str(kb_path), "--non-interactive", "--max-rounds", "1"),
            *("--llm-url", server.url, "--llm-model", "slow", "--llm-timeout", "1"),
        )
        assert args.handler(args) == 0  # before: hung until killed, nothing printed
    trace = json.loads((out / "trace.json").read_text())
    failures = [step for step in trace["steps"] if step["step"] == "llm_failure"]
    assert len(failures) == 1 and "no complete reply within 1 s" in failures[0]["error"]
    assert {step["generator"] for step in trace["steps"] if step["step"] == "generate"} == {planner.PLANNER_NAME}
    assert "LLM 'slow' failed: no complete reply within 1 s" in capsys.readouterr().err


def test_llm_timeout_must_be_a_finite_positive_number(tmp_path, capsys):
    for value in ("0", "inf", "nan"):
        args = _plan_args(CASE_1_MEC, "-o", str(tmp_path / "plan"), "--llm-timeout", value)
        assert args.handler(args) == 2
        assert f"--llm-timeout must be a finite number of seconds > 0, got {float(value)}" in capsys.readouterr().err
