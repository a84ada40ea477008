"""``armait run``: the report files, the summary against the table, a self-contained HTML report that renders in
headless Chromium, the MEC plumbing and the command's input errors."""

from __future__ import annotations

import base64
import csv
import html
import os
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path
from types import SimpleNamespace

os.environ.setdefault("HAYSTACK_TELEMETRY_ENABLED", "False")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from armait.cli import main  # noqa: E402
from armait.outputs import MANIFEST, files_under, foreign_entries, manifest_files, write_manifest  # noqa: E402
from armait.report import (  # noqa: E402
    LEARNED,
    MEC_REPORT_COLUMNS,
    format_cells,
    learning_curve_plot,
    percent_change,
    read_monitor_episodes,
    summary_sentence,
    trajectory_plot,
)

#: Served by the shipped dc50 checkpoint (4 UAVs, N <= 50), so nothing is trained.
MISSION = (
    "Dispatch 4 UAVs to collect data from 20 IoT devices in a 1000 x 1000 m area, 150 MB storage per UAV, "
    "2550 mAh battery, minimising total energy consumption"
)
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
SUMMARY = re.compile(
    r"uses (?P<x>[\d.]+) Wh on average over (?P<n>\d+) held-out instances?, (?P<y>[\d.]+) % (?P<ydir>above|below) "
    r"PyVRP \((?P<pyvrp>[\d.]+) Wh\) and (?P<z>[\d.]+) % (?P<zdir>above|below) the best heuristic, "
    r"(?P<best>[a-z+-]+) \((?P<best_wh>[\d.]+) Wh\), "
    r"in (?P<t>[\d.]+) s per instance\."
)


@pytest.fixture(scope="module")
def qdrant(tmp_path_factory: pytest.TempPathFactory) -> str:
    """One knowledge-base folder for the module: ingesting it is most of a run's time."""
    return str(tmp_path_factory.mktemp("qdrant"))


@pytest.fixture(scope="module")
def shipped_run(tmp_path_factory: pytest.TempPathFactory, qdrant: str) -> Path:
    """One ``armait run`` with the shipped checkpoint on 2 fixed held-out instances, shared by the tests below."""
    out = tmp_path_factory.mktemp("run") / "report"
    argv = ["run", MISSION, "--out", str(out), "--instances", "2", "--time-limit", "0.2", "--search", "greedy"]
    assert main([*argv, "--qdrant-path", qdrant]) == 0
    return out


def test_run_writes_every_plan_it_flew(shipped_run: Path) -> None:
    import json

    from armait_envs.data_collection import UavDataCollectionEnv

    record = json.loads((shipped_run / "plan.json").read_text())
    assert len(record["instances"]) == 2
    rows = planner_rows(shipped_run)
    for name in rows:
        energies = []
        for item in record["instances"]:
            plan = item["plans"][name]
            env = UavDataCollectionEnv(n_devices=len(item["data_mb"]), n_uavs=4)
            instance = {key: np.asarray(item[key]) for key in ("depot_xy", "devices_xy", "data_mb")}
            info = env.replay_routes(plan["routes"], instance=instance)
            assert info["energy_wh"] == pytest.approx(plan["energy_wh"], rel=1e-12)
            energies.append(info["energy_wh"])
        assert float(rows[name]["energy_wh"]) == pytest.approx(np.mean(energies), abs=0.01)


def report_table(markdown: str) -> tuple[list[str], dict[str, list[str]]]:
    """The comparison table of report.md: its header and planner -> cells."""
    lines = [line for line in markdown.splitlines() if line.startswith("| planner |")]
    assert len(lines) == 1, "report.md must have exactly one comparison table"
    block = markdown[markdown.index(lines[0]) :].splitlines()
    rows = []
    for line in block[2:]:
        if not line.startswith("|"):
            break
        rows.append([cell.strip() for cell in line.strip("|").split("|")])
    header = [cell.strip() for cell in block[0].strip("|").split("|")]
    return header, {row[0]: row for row in rows}


def summary_of(markdown: str) -> str:
    """The first paragraph after the title."""
    paragraphs = [part.strip() for part in markdown.split("\n\n") if part.strip()]
    assert paragraphs[0].startswith("# ")
    return paragraphs[1]


def planner_rows(out: Path) -> dict[str, dict[str, str]]:
    with (out / "energy.csv").open() as stream:
        return {row["planner"]: row for row in csv.DictReader(stream)}


def test_run_writes_the_report_files(shipped_run: Path) -> None:
    names = {path.name for path in shipped_run.iterdir()}
    planners = [LEARNED, "pyvrp", "greedy4", "nearest", "savings", "sweep", "sweep-tours"]
    expected = {"report.md", "report.html", "run.log", "energy.md", "energy.csv", "energy.png", "plan"}
    assert expected | {f"routes_{name}.png" for name in planners} <= names
    assert list(planner_rows(shipped_run)) == planners
    for name in ["energy.png", *(f"routes_{name}.png" for name in planners)]:
        assert (shipped_run / name).read_bytes().startswith(PNG_MAGIC)
    leftovers = [name for name in names if name.startswith(".") and name != MANIFEST]
    assert not leftovers, "a temporary file of an atomic write was left behind"
    assert manifest_files(shipped_run) == set(files_under(shipped_run)) - {MANIFEST}
    log = (shipped_run / "run.log").read_text()
    for step in ("[1/4] plan", "[2/4] learned planner: shipped checkpoint dc50", "[3/4] compare", "[4/4] report"):
        assert step in log
    markdown = (shipped_run / "report.md").read_text()
    assert summary_of(markdown) in log
    for section in ("## Plan", "## Why: the planner's trace", "## Comparison on 2 held-out instances", "## Plots"):
        assert section in markdown
    assert "armait/UavDataCollection-v0" in markdown and "submit_spec" in markdown  # the plan and its trace
    assert not (shipped_run / "learning_curve.png").exists()  # nothing was trained


def test_summary_sentence_agrees_with_the_table(shipped_run: Path) -> None:
    markdown = (shipped_run / "report.md").read_text()
    summary = summary_of(markdown)
    match = SUMMARY.search(summary)
    assert match, summary
    # the shipped planners have no Mamba layer, and the report says so in plain words
    assert "MAIT in its attention-only configuration (6 attention layers, no Mamba layer)" in summary
    header, rows = report_table(markdown)
    energy, solve_time = header.index("energy (Wh)"), header.index("solve time (s)")
    learned = float(rows[LEARNED][energy])
    pyvrp = float(rows["pyvrp"][energy])
    heuristics = {name: float(row[energy]) for name, row in rows.items() if name not in (LEARNED, "pyvrp")}
    best = min(heuristics, key=heuristics.get)
    assert float(match["x"]) == learned and match["t"] == rows[LEARNED][solve_time]
    assert float(match["pyvrp"]) == pyvrp and match["best"] == best and float(match["best_wh"]) == heuristics[best]
    assert int(match["n"]) == 2
    above_pyvrp = 100 * (learned - pyvrp) / pyvrp
    above_best = 100 * (learned - heuristics[best]) / heuristics[best]
    assert match["y"] == f"{abs(above_pyvrp):.1f}" and match["ydir"] == ("below" if above_pyvrp < 0 else "above")
    assert match["z"] == f"{abs(above_best):.1f}" and match["zdir"] == ("below" if above_best < 0 else "above")
    page = (shipped_run / "report.html").read_text()
    first = re.search(r'<p class="summary">(.*?)</p>', page, flags=re.S)
    assert first and html.unescape(first[1]) == summary


class _References(HTMLParser):
    """Every tag and every attribute that can make a browser fetch something."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[str] = []
        self.references: list[tuple[str, str, str]] = []
        self.images: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append(tag)
        for name, value in attrs:
            if name in ("src", "href", "srcset", "data", "poster", "action", "background"):
                self.references.append((tag, name, value or ""))
            if tag == "img" and name == "src":
                self.images.append(value or "")


def test_report_html_is_self_contained(shipped_run: Path) -> None:
    page = (shipped_run / "report.html").read_text()
    parser = _References()
    parser.feed(page)
    assert not {"script", "link", "iframe", "object", "embed"} & set(parser.tags)
    assert "url(" not in page and "@import" not in page
    assert parser.references and all(name == "src" and tag == "img" for tag, name, _ in parser.references)
    # Each embedded image is the PNG file report.md links to, in the same order.
    linked = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", (shipped_run / "report.md").read_text())
    assert len(linked) == len(parser.images) >= 5
    for name, src in zip(linked, parser.images, strict=True):
        prefix = "data:image/png;base64,"
        assert src.startswith(prefix)
        assert base64.b64decode(src[len(prefix) :], validate=True) == (shipped_run / name).read_bytes()


def test_learned_planner_and_baselines_on_the_fixed_instances(shipped_run: Path) -> None:
    rows = planner_rows(shipped_run)
    assert float(rows[LEARNED]["invalid_actions"]) == 0.0
    assert float(rows[LEARNED]["uncollected"]) == 0.0
    assert float(rows["pyvrp"]["uncollected"]) == 0.0
    pyvrp = float(rows["pyvrp"]["energy_wh"])
    assert 0 < pyvrp < float(rows["sweep"]["energy_wh"])
    assert pyvrp < float(rows["greedy4"]["energy_wh"])


def chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if found := shutil.which(name):
            return found
    return "/usr/bin/chromium" if Path("/usr/bin/chromium").is_file() else None


#: Appended to a copy of the report: marks <body> with "loaded/total" images once the page has loaded.
IMAGE_CHECK = """<script>
window.addEventListener("load", () => {
  const images = Array.from(document.images);
  const loaded = images.filter((image) => image.complete && image.naturalWidth > 0).length;
  document.body.setAttribute("data-images-loaded", loaded + "/" + images.length);
});
</script>"""


@pytest.mark.skipif(chromium() is None, reason="no Chromium here (Debian: apt-get install -y chromium)")
def test_report_html_renders_in_headless_chromium(shipped_run: Path, tmp_path: Path) -> None:
    page = (shipped_run / "report.html").read_text()
    copy = tmp_path / "report.html"  # beside nothing else: the images can only come from the page itself
    copy.write_text(page.replace("</body>", IMAGE_CHECK + "</body>"))
    command = [
        str(chromium()),
        "--headless",
        "--no-sandbox",  # root in a container
        "--disable-gpu",
        "--disable-dev-shm-usage",
        f"--user-data-dir={tmp_path / 'profile'}",
        "--virtual-time-budget=30000",
        "--dump-dom",
        copy.as_uri(),
    ]
    result = subprocess.run(command, capture_output=True, text=True, timeout=180, check=False)
    assert result.returncode == 0, result.stderr[-2000:]
    marked = re.search(r'data-images-loaded="(\d+)/(\d+)"', result.stdout)
    assert marked, f"the load handler never ran: {result.stdout[:500]!r} {result.stderr[-1000:]!r}"
    loaded, total = int(marked[1]), int(marked[2])
    assert total == page.count("<img ") >= 5
    assert loaded == total


def test_run_rejects_bad_input_on_stderr_without_writing(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    cases = [
        (["run", "asdf qwerty", "--out", str(tmp_path / "m")], "mission", tmp_path / "m"),
        (["run", MISSION, "--out", str(blocker / "sub")], "--out", blocker / "sub"),
        (["run", MISSION, "--search", "beam", "--out", str(tmp_path / "s")], "--search", tmp_path / "s"),
        (["run", MISSION, "--instances", "0", "--out", str(tmp_path / "i")], "--instances", tmp_path / "i"),
        (["run", MISSION, "--timesteps", "0", "--out", str(tmp_path / "t")], "--timesteps", tmp_path / "t"),
        (["run", MISSION, "--time-limit", "0", "--out", str(tmp_path / "l")], "--time-limit", tmp_path / "l"),
    ]
    for argv, word, out in cases:
        assert main(argv) == 2, argv
        captured = capsys.readouterr()
        assert captured.err.startswith("armait run: error: ") and word in captured.err, captured.err
        assert "Traceback" not in captured.err + captured.out
        assert not out.exists()
    with pytest.raises(SystemExit) as exit_info:  # argparse's own errors have the same form
        main(["run", "--timesteps", "many"])
    assert exit_info.value.code == 2 and "armait run: error: " in capsys.readouterr().err


def test_a_mission_the_planner_cannot_complete_leaves_no_folder(
    tmp_path: Path, qdrant: str, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "missing"
    mission = "Dispatch UAVs to collect data from IoT devices, minimising energy"
    assert main(["run", mission, "--out", str(out), "--qdrant-path", qdrant]) == 2
    err = capsys.readouterr().err
    assert err.startswith("armait run: error: missing critical parameter") and "n_uavs" in err
    assert not out.exists()


def test_summary_sentence_says_below_and_rejects_a_zero_reference() -> None:
    header = ["planner", "energy (Wh)", "solve time (s)"]
    cells = [[LEARNED, "9.00", "1.50"], ["pyvrp", "10.00", "2.00"], ["greedy4", "12.00", "0.01"]]
    cells += [["savings", "9.00", "0.01"], ["nearest", "9.90", "0.01"]]
    sentence = summary_sentence(header, cells, True, 1, "test")
    assert "9.00 Wh on average over 1 held-out instance," in sentence
    assert "10.0 % below PyVRP (10.00 Wh)" in sentence
    assert "0.0 % above the best heuristic, savings (9.00 Wh)" in sentence and "greedy4" not in sentence
    with pytest.raises(ValueError, match="positive"):
        percent_change(1.0, 0.0)


def test_an_mec_mission_flies_the_continuous_planner_and_the_report_names_it(tmp_path: Path, qdrant: str) -> None:
    """Issue 24: a mission the continuous checkpoint serves (M = 4 UAVs) is flown in the paper's action space."""
    mission = (
        "Deploy 4 UAVs as mobile edge computing servers for 100 users over 60 slots in a 1000 x 1000 m area, "
        "minimising the users' energy"
    )
    out = tmp_path / "mec"
    assert main(["run", mission, "--out", str(out), "--instances", "1", "--qdrant-path", qdrant]) == 0
    summary = summary_of((out / "report.md").read_text())
    assert summary.startswith("The learned planner (MAIT + T-GRPO, the continuous planner (a heading and a distance")
    assert "shipped checkpoint mec100-continuous.pt" in summary and "priced search" in summary
    assert "[2/4] learned planner: shipped checkpoint mec100-continuous.pt" in (out / "run.log").read_text()


def test_mec_comparison_records_trajectories_and_summarises_in_joules() -> None:
    from armait.pipeline import mec_row
    from armait.run import compare
    from armait_envs.mec_baselines import RandomMoves

    spec = SimpleNamespace(
        scenario="mec", env_id="armait/UavMec-v0", env_kwargs={"n_ues": 12, "n_uavs": 2, "n_slots": 4}
    )
    args = SimpleNamespace(instances=2, seed=3, time_limit=0.1)
    result = compare(RandomMoves(), spec, args, lambda message: None)  # a stand-in for the learned planner
    assert not result["routing"]
    paths, results = result["paths"], result["results"]
    assert list(paths) == [
        *(LEARNED, "all_local", "hover", "random_moves", "kmeans_hover", "greedy_move"),
        *("one_step_pricing", "grid-priced"),  # the priced non-learned rows (issue 36)
    ]
    start = result["instances"][0]["uav_xy"]
    for name, path in paths.items():
        if name == "all_local":  # flies its own env copy: only the start
            assert path.shape == (1, 2, 2)
        else:
            assert path.shape == (5, 2, 2)
            np.testing.assert_allclose(path[-1], results[name][0]["uav_xy"])
        np.testing.assert_allclose(path[0], start)
    assert not np.allclose(paths[LEARNED][1], start)  # random moves did move: the steps were recorded
    rows = [mec_row(name, infos) for name, infos in results.items()]
    header = ["planner", *(title for _, title, _ in MEC_REPORT_COLUMNS)]
    cells = format_cells(rows, MEC_REPORT_COLUMNS)
    sentence = summary_sentence(header, cells, False, 2, "test")
    energy = float(cells[0][1])
    greedy = float(next(row for row in cells if row[0] == "greedy_move")[1])
    change = percent_change(energy, greedy)
    assert f"spends {cells[0][1]} J of episode UE energy" in sentence
    assert f"{abs(change):.1f} % {'below' if change < 0 else 'above'} greedy_move ({greedy:.0f} J)" in sentence
    assert all(name in sentence for name in ("all_local", "random_moves", "kmeans_hover", "grid-priced"))
    # The claim against the strongest non-learned row, here the priced search over the grid.
    best = min(cells[1:], key=lambda row: float(row[1]))
    assert best[0] == "grid-priced"
    change = percent_change(energy, float(best[1]))
    assert f"{abs(change):.1f} % {'below' if change < 0 else 'above'} the best baseline, grid-priced" in sentence
    env = result["env"]
    png = trajectory_plot(result["instances"][0], paths[LEARNED], env.coverage_radius, env.area, LEARNED, energy)
    assert png.startswith(PNG_MAGIC)


def test_learning_curve_merges_the_monitor_files_in_time_order(tmp_path: Path) -> None:
    (tmp_path / "0.monitor.csv").write_text('#{"t_start": 0}\nr,l,t\n-5.0,8,1.0\n-3.0,8,3.0\n')
    (tmp_path / "1.monitor.csv").write_text('#{"t_start": 0}\nr,l,t\n-4.0,6,2.0\n')
    steps, returns = read_monitor_episodes(tmp_path)
    np.testing.assert_array_equal(steps, [8, 14, 22])
    np.testing.assert_array_equal(returns, [-5.0, -4.0, -3.0])
    assert learning_curve_plot(steps, returns).startswith(PNG_MAGIC)


def test_run_trains_when_asked_and_reports_the_learning_curve(tmp_path: Path, qdrant: str) -> None:
    out = tmp_path / "trained"
    mission = MISSION.replace("Dispatch 4 UAVs", "Dispatch 2 UAVs").replace("20 IoT devices", "8 IoT devices")
    argv = ["run", mission, "--out", str(out), "--timesteps", "64", "--instances", "1", "--time-limit", "0.1"]
    assert main([*argv, "--threads", "1", "--qdrant-path", qdrant]) == 0
    assert (out / "learning_curve.png").read_bytes().startswith(PNG_MAGIC)
    assert list((out / "logs" / "tgrpo").glob("*/*.monitor.csv"))
    markdown = (out / "report.md").read_text()
    assert "trained here for 64 steps" in summary_of(markdown) and "(learning_curve.png)" in markdown
    assert "[2/4] train: T-GRPO + MAIT for 64 steps" in (out / "run.log").read_text()
    assert float(planner_rows(out)[LEARNED]["invalid_actions"]) == 0.0


# ------------------------------------------------------------------ issue 26: one run per folder, whole or not at all
def old_run(out: Path) -> dict[str, str]:
    """A finished run of another mission in ``out``; returns its files' text by relative path."""
    (out / "plan").mkdir(parents=True)
    (out / "report.md").write_text("# armait run report\n\n50 devices\n")
    (out / "plan" / "spec.yaml").write_text("env_kwargs: {n_devices: 50}\n")
    write_manifest(out, "run", ["report.md", "plan/spec.yaml"])
    return files_of(out)


def files_of(out: Path) -> dict[str, str]:
    """The text of every file under ``out`` but its manifest, by relative path."""
    return {str(path.relative_to(out)): path.read_text() for path in out.rglob("*") if path.is_file()} | (
        {MANIFEST: "listed: " + " ".join(sorted(manifest_files(out)))} if (out / MANIFEST).exists() else {}
    )


def test_run_refuses_a_folder_holding_another_run_without_force(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "report"
    before = old_run(out)
    assert main(["run", MISSION, "--out", str(out), "--qdrant-path", str(tmp_path / "never-opened")]) == 2
    err = capsys.readouterr().err  # before: planned into it and overwrote its report.md
    assert err.startswith("armait run: error: --out") and "--force" in err and len(err.splitlines()) == 1
    assert files_of(out) == before and sorted(p.name for p in tmp_path.iterdir()) == ["report"]


def test_an_interrupted_run_leaves_the_old_folder_whole(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "report"
    before = old_run(out)

    def plan_then_interrupt(mission: str, folder: Path, qdrant_path: str | None) -> None:
        folder.mkdir(parents=True)
        (folder / "spec.yaml").write_text("env_kwargs: {n_devices: 100}\n")  # the new run's plan, half-way
        raise KeyboardInterrupt

    monkeypatch.setattr("armait.pipeline.plan", plan_then_interrupt)
    assert main(["run", MISSION, "--out", str(out), "--force"]) == 130
    assert "armait run: interrupted" in capsys.readouterr().err
    # before: the old report.md beside the new plan/spec.yaml
    assert files_of(out) == before and sorted(p.name for p in tmp_path.iterdir()) == ["report"]


def test_a_forced_run_replaces_the_whole_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import armait.run

    out = tmp_path / "report"
    old_run(out)
    monkeypatch.setattr(
        armait.run, "write_run", lambda args, mission, folder: (folder.work / "report.md").write_text("new")
    )
    assert main(["run", MISSION, "--out", str(out), "--force"]) == 0
    assert files_of(out) == {"report.md": "new", MANIFEST: "listed: report.md"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]


# ----------------------------------------------------------- issue 39 item 1: --force deletes nothing of the user's
def test_a_forced_run_refuses_a_folder_holding_the_users_files(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    import armait.run

    out = tmp_path / "victim"
    out.mkdir()
    (out / "thesis.tex").write_text("\\section{mine}")
    (out / "data.csv").write_text("a,b\n")
    monkeypatch.setattr(armait.run, "write_run", lambda *args: pytest.fail("the run started"))
    assert main(["run", MISSION, "--out", str(out)]) == 2
    err = capsys.readouterr().err  # before: the refusal suggested --force, which then deleted both files
    assert "'data.csv' and 1 more" in err and "--force" not in err
    assert main(["run", MISSION, "--out", str(out), "--force"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("armait run: error: --out") and "'data.csv' and 1 more" in err and len(err.splitlines()) == 1
    assert sorted(p.name for p in out.iterdir()) == ["data.csv", "thesis.tex"]
    assert (out / "thesis.tex").read_text() == "\\section{mine}"


def test_a_forced_run_refuses_an_earlier_run_the_user_added_to(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import armait.run

    out = tmp_path / "report"
    old_run(out)
    (out / "plan" / "notes.txt").write_text("my notes")  # in a folder the run made
    (out / "report.md").unlink()
    (out / "report.md").symlink_to(tmp_path / "elsewhere.md")  # a listed file that is a link now
    before = {path.name for path in out.rglob("*")}
    monkeypatch.setattr(armait.run, "write_run", lambda *args: pytest.fail("the run started"))
    with pytest.raises(armait.run.RunError, match="'plan/notes.txt' and 1 more"):
        armait.run.check_out(str(out), force=True)
    assert {path.name for path in out.rglob("*")} == before


def test_a_file_added_while_the_run_worked_keeps_the_old_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import armait.run

    out = tmp_path / "report"
    before = old_run(out)

    def write_run(args: object, mission: str, folder: armait.run.RunFolder) -> None:
        (folder.work / "report.md").write_text("new")
        (out / "thesis.tex").write_text("mine")  # the user saves into the folder meanwhile

    monkeypatch.setattr(armait.run, "write_run", write_run)
    assert main(["run", MISSION, "--out", str(out), "--force"]) == 2
    assert files_of(out) == {**before, "thesis.tex": "mine"} and sorted(p.name for p in tmp_path.iterdir()) == [
        "report"
    ]


def test_foreign_entries_follow_the_manifest(tmp_path: Path) -> None:
    (tmp_path / "a" / "b").mkdir(parents=True)
    (tmp_path / "a" / "b" / "x.png").write_bytes(b"x")
    (tmp_path / "empty").mkdir()
    (tmp_path / "y.md").write_text("y")
    assert foreign_entries(tmp_path) == ["a", "a/b", "a/b/x.png", "empty", "y.md"]  # no manifest: nothing is armait's
    write_manifest(tmp_path, "run", ["a/b/x.png", "y.md", "gone.txt"])
    assert foreign_entries(tmp_path) == ["empty"] and manifest_files(tmp_path) == {"a/b/x.png", "y.md"}
    assert foreign_entries(tmp_path, only=["y.md", "z.md"]) == []
    (tmp_path / MANIFEST).write_text("[not, a manifest")
    assert foreign_entries(tmp_path, only=["y.md"]) == ["y.md"]


def test_ctrl_c_while_planning_leaves_no_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    def interrupted(*args: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr("armait.pipeline.plan", interrupted)
    assert main(["run", MISSION, "--out", str(tmp_path / "a" / "new")]) == 130
    assert "Traceback" not in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []  # before: an empty --out folder


def test_run_out_under_a_file_or_empty_is_refused_clearly(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a-file").write_text("")
    assert main(["run", MISSION, "--out", "a-file/sub/out"]) == 2
    err = capsys.readouterr().err  # before: "[Errno 17] File exists"
    assert "'a-file/sub/out' cannot be created:" in err and "is a file, not a folder" in err
    assert main(["run", MISSION, "--out", ""]) == 2  # before: the run went into the current folder
    assert capsys.readouterr().err.startswith("armait run: error: --out is empty")
    assert [p.name for p in tmp_path.iterdir()] == ["a-file"]
