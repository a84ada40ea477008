"""Issue 39 item 12, the minor groups: the Python API's messages, options that would be ignored, constants beyond the
solvers' integer model, a key an LLM endpoint quotes back, shipped and input files as outputs, digit groups and bytes
in missions, Markdown that stays text, a held knowledge-base folder, and PyVRP's tours on co-located devices.

Each test failed before its fix (the comment says how)."""

from __future__ import annotations

import hashlib
import http.server
import io
import json
import os
import re
import shutil
import threading
from pathlib import Path

os.environ.setdefault("HAYSTACK_TELEMETRY_ENABLED", "False")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch as th  # noqa: E402

import armait.checkpoint_io as checkpoint_io  # noqa: E402
from armait.checkpoint_io import read_checkpoint  # noqa: E402
from armait.checkpoints import load_planner  # noqa: E402
from armait.cli import main  # noqa: E402
from armait.outputs import check_output_folder, check_output_target  # noqa: E402
from armait.planner import LearnedPlanner, make_policy  # noqa: E402
from armait.recipes import CPU_POLICY  # noqa: E402
from armait_envs.data_collection import UavDataCollectionEnv  # noqa: E402
from armait_envs.mec import UavMecEnv  # noqa: E402
from armait_envs.solvers import (  # noqa: E402
    MAX_MODEL_UNITS,
    GreedySolver,
    NearestSolver,
    PyVrpSolver,
    SavingsSolver,
    integer_model,
)

TINY_POLICY = {**CPU_POLICY, "d_model": 32, "n_heads": 4, "n_layers": 1}
ENV_KWARGS = {"n_devices": 8, "n_uavs": 2}


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    th.manual_seed(0)
    planner = LearnedPlanner(make_policy(ENV_KWARGS, TINY_POLICY), ENV_KWARGS, metadata={"policy_kwargs": TINY_POLICY})
    return planner.save(tmp_path / "tiny.pt")


@pytest.fixture
def instances(tmp_path: Path) -> Path:
    items = []
    for seed in range(2):
        instance = UavDataCollectionEnv(n_devices=6, n_uavs=2).sample_instance(seed=seed)
        items.append({key: value.tolist() for key, value in instance.items()} | {"n_uavs": 2})
    path = tmp_path / "in.json"
    path.write_text(json.dumps(items))
    return path


def error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


# ------------------------------------------------------------------ Python API errors
def test_load_planner_names_a_folder_and_an_empty_path(tmp_path: Path, tiny: Path) -> None:
    # before: both read "checkpoint ... does not exist" ('.' for the empty name)
    with pytest.raises(ValueError, match=r"path '.*' is a folder, not a checkpoint file.*\(it holds tiny\.pt\)"):
        load_planner(tmp_path)
    with pytest.raises(ValueError, match=r"path is empty \(''\)"):
        load_planner("")
    with pytest.raises(ValueError, match=r"sectors is empty"):
        load_planner(tiny, sectors="")
    with pytest.raises(ValueError, match=r"checkpoint is empty"):
        read_checkpoint("")
    with pytest.raises(ValueError, match=r"path must be a path \(str or os.PathLike\), got 3"):
        load_planner(3)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"path '.*missing\.pt' does not exist"):
        load_planner(tmp_path / "missing.pt")


def test_device_errors_name_the_argument_and_the_value(tiny: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # before: torch's RuntimeError ("Expected one of cpu, cuda, ipu, ...") and AssertionError passed through
    with pytest.raises(ValueError, match=r"device must be 'auto', 'cpu', 'cuda' or 'cuda:N', got 'bogus'"):
        load_planner(tiny, device="bogus")
    with pytest.raises(ValueError, match=r"device must be .* got 3 \(int\)"):
        load_planner(tiny, device=3)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"device must be a CPU or CUDA device, got 'meta'"):
        load_planner(tiny, device="meta")
    monkeypatch.setattr(th.cuda, "is_available", lambda: False)
    with pytest.raises(ValueError, match=r"device='cuda:7': torch .* sees no CUDA device"):
        load_planner(tiny, device="cuda:7")
    planner = load_planner(tiny, device="cpu")
    assert planner.to(th.device("cpu")) is planner and planner.to("auto").policy.device.type == "cpu"


def test_a_route_planner_on_the_mec_env_is_a_value_error(tiny: Path) -> None:
    # before: a bare KeyError: 'data_mb' from deep inside the decomposition
    env = UavMecEnv(n_ues=6, n_uavs=2, n_slots=3)
    instance = env.sample_instance(0)
    refusal = r"plans routes for the data-collection env .* UavMecEnv plans trajectories"
    for planner in (load_planner(tiny), GreedySolver()):
        with pytest.raises(ValueError, match=refusal):
            planner.evaluate(env, instance)
    with pytest.raises(ValueError, match=r"LearnedPlanner \(learned\) plans routes"):
        load_planner(tiny).solve(instance, env)


# ------------------------------------------------------------------ options that would be ignored
@pytest.mark.parametrize("planners", ["pyvrp", "savings,nearest"])
def test_solve_refuses_a_checkpoint_no_planner_flies(
    planners: str, instances: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # before: exit 0, the option silently ignored
    out = tmp_path / "out.json"
    argv = ["solve", "--instances", str(instances), "--planners", planners, "--json", str(out)]
    assert main([*argv, "--checkpoint", "/nonexistent.pt"]) == 2
    assert "--checkpoint '/nonexistent.pt' serves the learned planners" in error_line(capsys)
    assert main([*argv, "--distance-bias", "1"]) == 2
    assert "--distance-bias 1.0 serves the learned planners" in error_line(capsys)
    assert not out.exists()


def test_solve_refuses_a_missing_checkpoint_before_planning(
    instances: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out.json"
    argv = ["solve", "--instances", str(instances), "--planners", "learned,pyvrp", "--json", str(out)]
    assert main([*argv, "--checkpoint", str(tmp_path / "none.pt")]) == 2
    assert "--checkpoint " in (line := error_line(capsys)) and "none.pt' does not exist" in line
    assert main([*argv, "--checkpoint", ""]) == 2  # before: the empty name fell back to the shipped checkpoint
    assert "--checkpoint is empty" in error_line(capsys)
    assert not out.exists()


def test_solve_mec_and_random_mode_refuse_a_checkpoint_they_would_ignore(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out.json"
    mec = ["solve", "--scenario", "mec", "--seeds", "1", "--n-ues", "6", "--n-slots", "3", "--json", str(out)]
    assert main([*mec, "--planners", "moves,hover", "--checkpoint", "/nonexistent.pt"]) == 2
    assert "--checkpoint '/nonexistent.pt' serves the continuous planners" in error_line(capsys)
    assert main([*mec, "--planners", "hover", "--distance-bias", "1"]) == 2
    assert "--distance-bias 1.0 is for data collection" in error_line(capsys)
    assert main(["solve", "--n-devices", "5", "--checkpoint", "/nonexistent.pt", "--out", str(tmp_path / "r")]) == 2
    assert "without --instances, solve runs the classical solvers alone" in error_line(capsys)
    assert not out.exists() and not (tmp_path / "r").exists()


def test_solve_json_records_the_checkpoint_that_flew(instances: Path, tiny: Path, tmp_path: Path) -> None:
    # before: the JSON named no checkpoint
    out = tmp_path / "out.json"
    argv = ["solve", "--instances", str(instances), "--planners", "learned,learned+pyvrp,savings", "--search", "greedy"]
    assert main([*argv, "--checkpoint", str(tiny), "--time-limit", "0.1", "--json", str(out)]) == 0
    record = {"path": str(tiny.resolve()), "sha256": hashlib.sha256(tiny.read_bytes()).hexdigest()}
    assert json.loads(out.read_text())["checkpoints"] == {"learned": record, "learned+pyvrp": record}


# ------------------------------------------------------------------ shipped and input files
@pytest.fixture
def shipped_copy(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The shipped folder, copied (dc50.pt and SHA256SUMS), standing in for the package's own."""
    folder = tmp_path / "shipped"
    folder.mkdir()
    for name in ("dc50.pt", "SHA256SUMS"):
        shutil.copyfile(checkpoint_io.SHIPPED_FOLDER / name, folder / name)
    monkeypatch.setattr(checkpoint_io, "SHIPPED_FOLDER", folder)
    return folder


def test_solve_never_writes_a_shipped_or_an_input_file(
    instances: Path, tiny: Path, shipped_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # before: `--json armait/checkpoints/dc50.pt` replaced the shipped checkpoint with the results
    shipped = shipped_copy / "dc50.pt"
    before = shipped.read_bytes()
    argv = ["solve", "--instances", str(instances), "--planners", "savings"]
    assert main([*argv, "--json", str(shipped)]) == 2
    assert "lies in the installed package folder" in error_line(capsys) and shipped.read_bytes() == before
    link = tmp_path / "link.json"
    link.symlink_to(shipped)  # a link to a shipped file is that file
    assert main([*argv, "--json", str(link)]) == 2
    assert "lies in the installed package folder" in error_line(capsys)
    learned = ["solve", "--instances", str(instances), "--planners", "learned", "--checkpoint", str(tiny)]
    checkpoint = tiny.read_bytes()
    assert main([*learned, "--json", str(tiny)]) == 2
    assert "is the --checkpoint file: writing it would destroy the input" in error_line(capsys)
    assert tiny.read_bytes() == checkpoint
    mec = ["solve", "--scenario", "mec", "--seeds", "1", "--planners", "continuous", "--checkpoint", str(tiny)]
    assert main([*mec, "--json", str(tiny)]) == 2
    assert "is the --checkpoint file" in error_line(capsys) and tiny.read_bytes() == checkpoint
    assert main(["solve", "--n-devices", "5", "--out", str(shipped_copy)]) == 2
    assert "--out " in (line := error_line(capsys)) and "lies in the installed package folder" in line
    assert sorted(path.name for path in shipped_copy.iterdir()) == ["SHA256SUMS", "dc50.pt"]


def test_set_prior_never_writes_its_own_input(tiny: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # before: --out equal to the checkpoint replaced it (the copy without the prior was lost)
    checkpoint = tiny.read_bytes()
    assert main(["set-prior", str(tiny), "--distance-bias", "1", "--out", str(tiny)]) == 2
    assert "is the checkpoint file: writing it would destroy the input" in error_line(capsys)
    assert tiny.read_bytes() == checkpoint


def test_no_output_lies_in_an_installed_package(tmp_path: Path) -> None:
    package = Path(checkpoint_io.__file__).resolve().parent  # armait/
    for target in (package / "checkpoints" / "dc50.pt", package / "new-output.json", package):
        with pytest.raises(ValueError, match=r"--json .* lies in the installed package folder"):
            check_output_target(target, "--json")
    for folder in (package / "checkpoints", package.parent / "envs" / "runs"):
        with pytest.raises(ValueError, match=r"--out .* lies in the installed package folder"):
            check_output_folder(folder, "--out")
    data = tmp_path / "data.json"
    data.write_text("[]")
    (tmp_path / "hard.json").hardlink_to(data)
    with pytest.raises(ValueError, match=r"is the --instances file"):
        check_output_target(tmp_path / "hard.json", "--json", {"--instances": data})
    assert check_output_target(tmp_path / "out.json", "--json", {"--instances": data, "--checkpoint": None})


# ------------------------------------------------------------------ constants beyond the integer model
@pytest.mark.parametrize(
    ("field", "value", "bound"),
    [("area_m", 1e300, "1e+06"), ("battery_mah", 1e300, "1e+09"), ("storage_mb", 1e300, "1e+09")]
    + [("speed_mps", 1e300, "1000"), ("uncollected_penalty_j", 1e300, "1e+12"), ("data_mb_high", 1e300, "1e+06")],
)
def test_absurd_constants_are_refused_by_name(field: str, value: float, bound: str) -> None:
    # before: accepted, then an OverflowError inside PyVRP or OR-Tools
    with pytest.raises(ValueError, match=re.escape(f"{field} must be <= {bound}, got 1e+300")):
        UavDataCollectionEnv(n_devices=3, **{field: value})


@pytest.mark.parametrize("field", ["area_m", "battery_mah"])
def test_solve_refuses_an_instance_constant_beyond_its_bound(
    field: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    item = {"depot_xy": [0.5, 0.5], "devices_xy": [[0.1, 0.2], [0.9, 0.8]], "data_mb": [1, 1], field: 1e300}
    (tmp_path / "in.json").write_text(json.dumps([item]))
    argv = ["solve", "--instances", str(tmp_path / "in.json"), "--planners", "pyvrp,savings"]
    assert main([*argv, "--json", str(tmp_path / "out.json")]) == 2  # before: "unexpected OverflowError", exit 1
    assert f"instances[0]: {field} must be <= " in error_line(capsys)


def test_constants_within_their_bounds_that_overflow_together_are_named() -> None:
    # each within its bound, together a 1e11 J flight per edge: before, an OverflowError in OR-Tools and PyVRP
    env = UavDataCollectionEnv(n_devices=3, n_uavs=1, area_m=1e6, speed_mps=1e-3, battery_mah=1e9, battery_v=1e4)
    instance = {"depot_xy": [0.0, 0.0], "devices_xy": [[1e6, 1e6], [0.0, 1e6], [1e6, 0.0]], "data_mb": [1, 1, 1]}
    instance = env.validate_instance(instance)
    for solver in (PyVrpSolver(0.1), SavingsSolver()):
        with pytest.raises(ValueError, match=r"beyond the 1e\+10 J the solvers' integer model holds.*speed_mps=0.001"):
            solver.solve(instance, env)


def test_a_huge_penalty_is_capped_without_changing_the_plan() -> None:
    # 1e12 J is 1e15 units per device, summed over N devices in int64 by PyVRP and OR-Tools: capped at what the model
    # holds, the plans are those of a penalty just inside it (1e9 J), which is used as it is
    plans, prizes = [], []
    for penalty in (1e9, 1e12):
        env = UavDataCollectionEnv(n_devices=6, n_uavs=2, battery_mah=300, uncollected_penalty_j=penalty)
        instance = env.sample_instance(0)
        prizes.append(integer_model(instance, env).prize)
        plans.append((SavingsSolver().solve(instance, env), PyVrpSolver(0.3).solve(instance, env, seed=0)))
    assert prizes == [10**12, MAX_MODEL_UNITS // 7] and plans[0] == plans[1]


# ------------------------------------------------------------------ PyVRP on co-located devices
@pytest.mark.parametrize("point", [(800.0, 800.0), (500.0, 500.0)], ids=["one-point", "at-the-depot"])
def test_pyvrp_flies_one_tour_where_one_suffices(point: tuple[float, float]) -> None:
    # before: two tours (91 + 9 devices), 47 % more energy at one point: 50 of 99 tied neighbours missed the merge
    env = UavDataCollectionEnv(n_devices=100, n_uavs=4)
    instance = {"depot_xy": np.array([500.0, 500.0]), "devices_xy": np.tile(point, (100, 1)), "data_mb": np.ones(100)}
    one_tour = env.replay_routes([list(range(100))], instance=instance)
    routes = PyVrpSolver(0.5).solve(instance, env, seed=0)
    info = env.replay_routes(routes, instance=instance)
    assert [len(route) for route in routes if route] == [100]
    assert info["uncollected"] == 0 and info["energy_j"] == pytest.approx(one_tour["energy_j"], rel=1e-12)
    assert NearestSolver().evaluate(env, instance)["energy_j"] == pytest.approx(info["energy_j"], rel=1e-12)


# ------------------------------------------------------------------ an API key quoted back by the endpoint
KEY = "sk-test-0123456789abcdef"


class _QuotingServer:
    """An OpenAI-compatible endpoint that answers 401, quoting the bearer token it was sent."""

    def __init__(self) -> None:
        class Handler(http.server.BaseHTTPRequestHandler):
            def do_POST(self) -> None:  # noqa: N802 - http.server's naming
                self.rfile.read(int(self.headers["Content-Length"]))
                token = self.headers.get("Authorization", "").removeprefix("Bearer ")
                body = json.dumps({"error": {"message": f"Incorrect API key provided: {token}.", "code": 401}})
                self.send_response(401)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body.encode())

            def log_message(self, *args: object) -> None:
                pass

        self.server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server.server_address[1]}/v1"

    def __enter__(self) -> _QuotingServer:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.shutdown()
        self.server.server_close()


def test_a_key_the_endpoint_quotes_back_is_redacted_everywhere(capsys: pytest.CaptureFixture[str]) -> None:
    from haystack.dataclasses import ChatMessage

    from armait_rag.llm import GuardedChatGenerator, LLMConfig, LLMReplyError
    from armait_rag.mission import StructuredQuery
    from armait_rag.redact import redact_text
    from armait_rag.session import Session

    session = Session(StructuredQuery(mission="m"), "m", "mec", "armait/UavMec-v0", {}, [])
    with _QuotingServer() as server:
        generator = GuardedChatGenerator(LLMConfig(url=server.url, model="m", api_key=KEY, timeout_s=10), session)
        with pytest.raises(LLMReplyError) as raised:
            generator.run(messages=[ChatMessage.from_user("plan")])
    err = capsys.readouterr().err
    assert "Incorrect API key provided: ***" in err and KEY not in err  # before: the key on stderr
    assert KEY not in str(raised.value) and raised.value.__cause__ is None
    trace = json.dumps(session.summary())
    assert "Incorrect API key provided: ***" in trace and KEY not in trace  # before: the key in trace.json
    assert redact_text(f"error {KEY}, again {KEY}") == "error ***, again ***"


# ------------------------------------------------------------------ digit groups and bytes in missions
MISSION = (
    "Dispatch 4 UAVs to collect data from {n} IoT devices in a 1000 x 1000 m area with 150 MB storage and "
    "{battery} mAh battery, minimising energy"
)


@pytest.mark.parametrize("mark", ["\u2018", "\u02bc", "\u2032", "\u00b4", "\u2007"])
def test_digit_groups_with_look_alike_separators_are_one_number(mark: str) -> None:
    from armait_rag.mission import parse_mission

    # before: "'000' is zero" for the devices and a silent 550 mAh battery
    query = parse_mission(MISSION.format(n=f"2{mark}000", battery=f"2{mark}550"), embedder=None)
    assert query.values["n_nodes"] == 2000 and query.values["battery_mah"] == 2550.0
    assert not query.issues


def test_an_unknown_digit_group_mark_is_asked_about_by_name() -> None:
    from armait_rag.mission import parse_mission

    query = parse_mission(MISSION.format(n="2`000", battery="2`550"), embedder=None)
    messages = {issue.field: issue.message for issue in query.issues}
    assert "is zero" not in messages["n_nodes"] and "'2`000' groups its digits with '`'" in messages["n_nodes"]
    assert "write 2550 (or 2,550)" in messages["battery_mah"] and "battery_mah" not in query.values


def test_undecodable_mission_bytes_are_one_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from armait_rag.mission import MissionError, validate_mission

    raw = MISSION.format(n=500, battery=2550).encode() + b" caf\xe9"
    mission = raw.decode("utf-8", "surrogateescape")  # what Python makes of a Latin-1 file on stdin or in argv
    with pytest.raises(MissionError, match=r"mission is not UTF-8 text: byte 0xe9 at character \d+"):
        validate_mission(mission)
    # before: three rounds refused by the spec's schema, two dumps and exit 1
    assert main(["plan", mission, "-o", str(tmp_path / "plan"), "--non-interactive"]) == 2
    assert "mission is not UTF-8 text: byte 0xe9" in error_line(capsys)
    monkeypatch.setattr("sys.stdin", io.TextIOWrapper(io.BytesIO(raw), encoding="utf-8"))  # a strict UTF-8 stdin
    assert main(["plan", "-", "-o", str(tmp_path / "plan"), "--non-interactive"]) == 2
    assert "mission is not UTF-8 text: byte 0xe9" in error_line(capsys)
    assert not (tmp_path / "plan").exists()


# ------------------------------------------------------------------ Markdown that stays text
def test_report_markdown_neutralises_html_links_and_fences() -> None:
    from armait.report import Block, Image, render_html, render_markdown

    mission = "Mission: <script>alert(1)</script> & ![x](http://example.com/t.png)\n# not a heading"
    blocks = [Block("p", mission), Block("code", "```\n<b>raw</b>"), Block("table", rows=[["planner"], ["<i>x</i>"]])]
    blocks.append(Block("list", rows=[["<img src=x onerror=alert(1)>"]]))
    blocks.append(Block("images", images=[Image("a.png", "<c>", b"")]))
    markdown = render_markdown("t", blocks)
    # before: <script> reached report.md as it was (report.html escaped it)
    assert "<script>" not in markdown and "&lt;script&gt;alert(1)&lt;/script&gt; &amp;" in markdown
    assert "<img" not in markdown and "<i>" not in markdown and "<b>raw</b>" in markdown  # code stays verbatim
    assert "!\\[x\\](http://example.com/t.png)" in markdown and "\n# not a heading" not in markdown
    assert "````\n```\n<b>raw</b>\n````" in markdown  # the fence outlasts the text's own backticks
    assert "![&lt;c&gt;](a.png)" in markdown
    assert "<script>" not in render_html("t", blocks)


# ------------------------------------------------------------------ a held knowledge-base folder
def test_a_held_knowledge_base_folder_names_its_holder_and_the_way_around(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from armait_rag.knowledge_base import HOLDER_FILE, KnowledgeBase, KnowledgeBaseBusy, default_qdrant_path

    monkeypatch.setenv("ARMAIT_QDRANT_PATH", str(tmp_path / "kb"))
    assert default_qdrant_path() == tmp_path / "kb"
    with KnowledgeBase() as first:
        assert first.store is not None and (tmp_path / "kb" / HOLDER_FILE).is_file()
        # before: "unexpected RuntimeError: Storage folder ... is already accessed by another instance"
        with pytest.raises(KnowledgeBaseBusy, match=rf"in use by armait process {os.getpid()} \(") as busy:
            _ = KnowledgeBase(path=tmp_path / "kb").store
        assert "--qdrant-path DIR or ARMAIT_QDRANT_PATH=DIR" in str(busy.value)
    assert not (tmp_path / "kb" / HOLDER_FILE).exists()
    with KnowledgeBase(path=tmp_path / "kb") as second:  # released: the next command opens it
        assert second.store is not None
