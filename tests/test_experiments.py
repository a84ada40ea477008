"""``armait reproduce``: each experiment's path on the test budget, its result files, resuming, bad arguments, and
the ATOM encoder it introduced."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from armait.cli import main
from armait.experiments import NAMES, experiments
from armait.experiments.engines import Unit
from armait.experiments.framework import makespan, mean_std, output_stem, run_units
from armait_policies.attention import TokenContext
from armait_policies.graph_encoders import knn_graph
from armait_policies.graph_transformer import EdgeAwareGraphAttention


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One folder for the module: the storage sweep reuses Table V's trained units, as it does for a user."""
    out = tmp_path_factory.mktemp("results")
    for name in ("table5", "storage"):
        assert main(["reproduce", name, "--smoke", "--seeds", "0", "1", "--out", str(out)]) == 0
    return out


def test_names_are_the_registered_experiments() -> None:
    assert tuple(experiments()) == NAMES


def test_table5_files_parse(results: Path) -> None:
    summary = json.loads((results / "table5-smoke.json").read_text())
    assert summary["seeds"] == [0, 1] and summary["mode"] == "smoke"
    # evaluated at the training size and at the target size
    assert [size["n_devices"] for size in summary["sizes"]] == [6, 12]
    for size in summary["sizes"]:
        assert [row["method"] for row in size["rows"]] == ["GNN", "GPN", "ATOM", "MAIT"]
        assert [row["method"] for row in size["anchors"]] == ["pyvrp", "sweep", "greedy4"]
        assert size["reference"]["checkpoint"] == "dc50.pt"
        for row in size["rows"]:
            assert row["energy_wh"]["n"] == 2 and row["energy_wh"]["mean"] > 0
            assert row["invalid_actions"] == 0
        assert sorted(size["ordering"]["ours"]) == sorted(size["ordering"]["paper"])
    # every hyperparameter of every method is recorded, so one row can be re-run alone
    assert summary["settings"]["recipes"]["ATOM"]["policy_kwargs"]["encoder"] == "atom"
    assert summary["settings"]["tgrpo"]["MAIT"]["group_size"] == summary["settings"]["budget"]["group_size"]
    assert summary["machine"]["torch_threads"] == 1
    table = (results / "table5-smoke.md").read_text()
    assert "| MAIT |" in table and "Ordering by cost" in table and "trained at N = 6, evaluated at N = 12" in table
    assert "## N = 6 (the training size)" in table and "## N = 12 (the paper's size)" in table
    assert (results / "table5-smoke.png").read_bytes().startswith(b"\x89PNG")


def test_storage_files_parse(results: Path) -> None:
    summary = json.loads((results / "storage-smoke.json").read_text())
    assert [(p["range"], p["storage_mb"]) for p in summary["points"]] == [("paper", 340.0), ("binding", 4.0)]
    for point in summary["points"]:
        assert [row["method"] for row in point["rows"]] == ["GNN", "GPN", "ATOM", "MAIT", "pyvrp", "sweep", "greedy4"]
        for row in point["rows"]:
            assert 0 <= row["storage_use"] <= 1 and 0 <= row["battery_use"] <= 1
    binding = summary["points"][1]["rows"]
    assert max(row["storage_use"] for row in binding) > 0.5  # 4 MB per UAV: storage is what ends the routes
    assert "| binding | 4 |" in (results / "storage-smoke.md").read_text()
    assert (results / "storage-smoke.png").read_bytes().startswith(b"\x89PNG")


@pytest.mark.parametrize(
    ("name", "methods", "metric"),
    [
        ("table3", ["A2C", "DDPG", "SAC", "PPO", "T-GRPO"], "energy_j"),
        ("table2", ["Transformer", "Linformer", "Performer", "MAIT-1", "MAIT-2"], "energy_j"),
        # highway-env steps at about 40 per second here and PPO's config rolls out 1,024 steps: over a minute
        pytest.param("highway", ["T-GRPO+MAIT", "PPO+MLP", "PPO+MAIT"], "return", marks=pytest.mark.slow),
    ],
)
def test_control_experiment_files_parse(name: str, methods: list[str], metric: str, tmp_path: Path) -> None:
    assert main(["reproduce", name, "--smoke", "--seeds", "0", "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / f"{name}-smoke.json").read_text())
    assert [row["method"] for row in summary["rows"]] == methods
    for row in summary["rows"]:
        assert row[metric]["n"] == 1
        (curve,) = row["curves"]
        assert curve[-1]["timesteps"] >= summary["settings"]["budget"]["timesteps"]
    # every method records its algorithm, policy and hyperparameters, so one row can be re-run alone
    for spec in summary["settings"]["methods"].values():
        assert {"algo", "policy", "policy_kwargs", "hyperparameters", "env_kwargs"} <= set(spec)
    assert "| method |" in (tmp_path / f"{name}-smoke.md").read_text()
    assert (tmp_path / f"{name}-smoke.png").read_bytes().startswith(b"\x89PNG")


@pytest.mark.parametrize("mode", ["quick", "default"])
def test_every_table3_algorithm_shares_the_mait_extractor(mode: str) -> None:
    from armait.experiments.control import DISPLACEMENT_WRAPPER, table3_settings

    methods = table3_settings(mode)["methods"]
    mait = methods["T-GRPO"]["policy_kwargs"]
    assert methods["PPO"]["policy_kwargs"] == mait and methods["A2C"]["policy_kwargs"] == mait
    # DDPG and SAC take the extractor alone: MaitPolicy's extractor options laid flat, the head's log-std dropped
    flat = {key: value for key, value in mait.items() if key not in ("extractor_kwargs", "log_std_init")}
    flat.update(mait.get("extractor_kwargs", {}), features="agents")
    for algo in ("SAC", "DDPG"):
        assert methods[algo]["policy"] == "MultiInputPolicy"
        assert methods[algo]["policy_kwargs"]["features_extractor"] == flat
    # every method acts in the paper's heading and distance as geofenced displacements
    assert {spec["env_wrapper"] for spec in methods.values()} == {DISPLACEMENT_WRAPPER}


def test_a_budget_setting_no_algorithm_of_its_kind_takes_is_refused_by_name() -> None:
    from armait.experiments.control import MEC_BUDGETS, MEC_ENV, spec_for

    budget = MEC_BUDGETS["smoke"].as_dict()
    # batch_size is A2C-less but PPO's and T-GRPO's: A2C's spec drops it, and nothing is refused
    assert "batch_size" not in spec_for("A2C", MEC_ENV, budget["env"], budget["policy"], budget)["hyperparameters"]
    for kind, algo, typo in (("on_policy", "PPO", "n_epoch"), ("off_policy", "SAC", "train_frequency")):
        bad = {**budget, kind: {**(budget[kind] or {}), typo: 2}}
        with pytest.raises(ValueError, match=rf"budget {kind} settings \['{typo}'\] are arguments of none of"):
            spec_for(algo, MEC_ENV, bad["env"], bad["policy"], bad)


def test_table3_reads_its_t_grpo_runs_from_table2s_mait_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from armait.experiments.control import table2_settings, table3_settings

    assert table3_settings("default")["shared"] == {"T-GRPO": ("table2", "MAIT-1")}
    assert table3_settings("default")["methods"]["T-GRPO"] == table2_settings("default")["methods"]["MAIT-1"]
    assert main(["reproduce", "table2", "--smoke", "--seeds", "0", "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    assert main(["reproduce", "table3", "--smoke", "--seeds", "0", "--out", str(tmp_path)]) == 0
    assert "table2-smoke/train/MAIT-1-s0.json: done before, skipped" in capsys.readouterr().out
    table2 = json.loads((tmp_path / "table2-smoke.json").read_text())
    table3 = json.loads((tmp_path / "table3-smoke.json").read_text())
    (mait1,) = [row for row in table2["rows"] if row["method"] == "MAIT-1"]
    (tgrpo,) = [row for row in table3["rows"] if row["method"] == "T-GRPO"]
    assert tgrpo["energy_j"] == mait1["energy_j"] and tgrpo["curves"] == mait1["curves"]


def test_a_killed_run_resumes_with_the_missing_unit_only(results: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (results / "units/table5-smoke/eval/N12/GPN-s1.json").unlink()
    capsys.readouterr()
    assert main(["reproduce", "table5", "--smoke", "--seeds", "0", "1", "--out", str(results)]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("[")]
    rerun = [line for line in lines if not line.endswith("done before, skipped")]
    assert len(rerun) == 1 and "eval/N12/GPN-s1.json" in rerun[0]


def test_the_units_folder_alone_resumes_without_the_training_runs(
    results: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """What a fresh clone has of a committed run: the units and the weights beside them, not ``runs/``."""
    import shutil

    clone = tmp_path / "clone"
    shutil.copytree(results / "units", clone / "units")
    (clone / "units/table5-smoke/eval/N12/MAIT-s0.json").unlink()
    capsys.readouterr()
    assert main(["reproduce", "table5", "--smoke", "--seeds", "0", "1", "--out", str(clone)]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("[")]
    assert (
        [line for line in lines if not line.endswith("done before, skipped")][0]
        .split(":")[0]
        .endswith("eval/N12/MAIT-s0.json")
    )
    assert not (clone / "runs").exists()
    rerun = json.loads((clone / "units/table5-smoke/eval/N12/MAIT-s0.json").read_text())["result"]
    original = json.loads((results / "units/table5-smoke/eval/N12/MAIT-s0.json").read_text())["result"]
    assert [p["energy_wh"] for p in rerun["plans"]] == [p["energy_wh"] for p in original["plans"]]


def test_a_unit_whose_output_is_missing_runs_again(tmp_path: Path) -> None:
    calls: list[int] = []

    def work() -> dict[str, int]:
        calls.append(1)
        (tmp_path / "a.pt").write_bytes(b"weights")
        return {"value": len(calls)}

    unit = Unit("a.json", {"name": "a"}, work, 1.0, ("a.pt",))
    run_units([unit], tmp_path, log=lambda _: None)
    run_units([unit], tmp_path, log=lambda _: None)
    assert len(calls) == 1
    (tmp_path / "a.pt").unlink()
    assert run_units([unit], tmp_path, log=lambda _: None)["a.json"] == {"value": 2}


RESULTS = Path(__file__).resolve().parents[1] / "results"
#: (experiment, mode) of every units folder committed under results/units (``table5-default``, ...).
COMMITTED = sorted(
    (folder.name.rsplit("-", 1)[0], folder.name.rsplit("-", 1)[1]) for folder in (RESULTS / "units").glob("*-*")
)


@pytest.mark.parametrize(("name", "mode"), COMMITTED)
def test_the_committed_units_match_the_current_configuration(name: str, mode: str) -> None:
    """Every unit file committed under ``results/units`` is one the current code would resume from, not refuse (a new
    recipe field, say, must not orphan the results already made)."""
    experiment = experiments()[name]
    settings = experiment.settings(mode)
    settings["runs_folder"], settings["units_folder"] = str(RESULTS / "runs"), str(RESULTS / "units")
    settings["device"] = "cpu"
    units = experiment.units(settings, [0, 1, 2])
    saved = [(unit, RESULTS / "units" / unit.path) for unit in units if (RESULTS / "units" / unit.path).is_file()]
    assert saved, f"results/units/{name}-{mode} holds no unit of the current configuration"
    for unit, path in saved:
        assert json.loads(path.read_text())["config"] == json.loads(json.dumps(unit.config)), path


def test_a_unit_of_another_configuration_is_refused(results: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = results / "units/table5-smoke/eval/N12/greedy4.json"
    saved = path.read_text()
    unit = json.loads(saved)
    unit["config"]["instances"] = 99
    path.write_text(json.dumps(unit))
    try:
        assert main(["reproduce", "table5", "--smoke", "--seeds", "0", "1", "--out", str(results)]) == 2
        assert "holds a result of another configuration" in capsys.readouterr().err
    finally:
        path.write_text(saved)


def test_run_units_skips_finished_units(tmp_path: Path) -> None:
    calls: list[str] = []

    def unit(name: str) -> Unit:
        return Unit(f"{name}.json", {"name": name}, lambda: calls.append(name) or {"value": len(calls)}, 1.0)

    first = run_units([unit("a"), unit("b")], tmp_path, log=lambda _: None)
    again = run_units([unit("a"), unit("b"), unit("c")], tmp_path, log=lambda _: None)
    assert calls == ["a", "b", "c"]
    assert again["a.json"] == first["a.json"] and again["c.json"] == {"value": 3}


def test_workers_run_units_side_by_side_and_each_after_the_units_it_needs(tmp_path: Path) -> None:
    def first() -> dict[str, bool]:  # returns once the third unit has started beside it (or after a minute)
        for _ in range(600):
            if (tmp_path / "c.started").is_file():
                return {"overlapped": True}
            time.sleep(0.1)
        return {"overlapped": False}

    def second() -> dict[str, bool]:
        return {"saw_first": (tmp_path / "a.json").is_file()}

    def third() -> dict[str, bool]:
        (tmp_path / "c.started").write_text("")
        return {}

    units = [
        Unit("a.json", {"name": "a"}, first, 1.0),
        Unit("b.json", {"name": "b"}, second, 1.0, needs=("a.json",)),
        Unit("c.json", {"name": "c"}, third, 1.0),
    ]
    results = run_units(units, tmp_path, log=lambda _: None, workers=2)
    assert results == {"a.json": {"overlapped": True}, "b.json": {"saw_first": True}, "c.json": {}}


def test_a_failing_worker_names_its_unit_and_keeps_the_finished_ones(tmp_path: Path) -> None:
    def fail() -> dict[str, int]:
        raise RuntimeError("boom")

    units = [Unit("ok.json", {"name": "ok"}, lambda: {"value": 1}, 1.0), Unit("bad.json", {"name": "bad"}, fail, 1.0)]
    with pytest.raises(RuntimeError, match=r"unit bad\.json failed"):
        run_units(units, tmp_path, log=lambda _: None, workers=2)
    assert json.loads((tmp_path / "ok.json").read_text())["result"] == {"value": 1}
    assert not (tmp_path / "bad.json").exists()


def test_workers_end_when_their_command_is_killed(tmp_path: Path) -> None:
    """A killed ``armait reproduce`` leaves no unit running that a restarted one would start a second time."""
    script = f"""
import os, pathlib, time
from armait.experiments.engines import Unit
from armait.experiments.framework import run_units
folder = pathlib.Path({str(tmp_path)!r})
def work(name):
    (folder / (name + ".pid")).write_text(str(os.getpid()))
    time.sleep(600)
    return {{}}
units = [Unit(name + ".json", {{}}, lambda name=name: work(name), 1.0) for name in "ab"]
run_units(units, folder, log=lambda _: None, workers=2)
"""
    command = subprocess.Popen([sys.executable, "-c", script])
    pids = [tmp_path / "a.pid", tmp_path / "b.pid"]
    for _ in range(600):
        if all(path.is_file() and path.read_text() for path in pids):
            break
        time.sleep(0.1)
    command.kill()
    command.wait()

    def running(pid: int) -> bool:
        try:  # a zombie waiting for a reaper has ended too
            return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
        except FileNotFoundError:
            return False

    workers = [int(path.read_text()) for path in pids]
    for _ in range(600):
        if not any(running(pid) for pid in workers):
            break
        time.sleep(0.1)
    assert not any(running(pid) for pid in workers)


def test_a_unit_must_need_earlier_units_only(tmp_path: Path) -> None:
    units = [Unit("a.json", {}, dict, 1.0, needs=("b.json",)), Unit("b.json", {}, dict, 1.0)]
    with pytest.raises(ValueError, match=r"unit a\.json needs b\.json, which is not an earlier unit"):
        run_units(units, tmp_path, log=lambda _: None)
    with pytest.raises(ValueError, match="workers must be >= 1, got 0"):
        run_units(units[1:], tmp_path, log=lambda _: None, workers=0)


def test_makespan_schedules_in_order_on_the_free_worker_after_the_needs() -> None:
    units = [Unit("a", {}, dict, 3.0), Unit("b", {}, dict, 1.0), Unit("c", {}, dict, 2.0, needs=("a",))]
    # by hand: a on worker 0 over [0, 3], b on worker 1 over [0, 1], c on worker 1 once a is done, over [3, 5]
    assert makespan(units, 2) == 5.0
    assert makespan(units, 1) == 6.0
    assert makespan([], 2) == 0.0


def test_mean_std_and_output_names() -> None:
    assert mean_std([1.0, 3.0]) == {"mean": 2.0, "std": pytest.approx(2**0.5), "n": 2}
    assert mean_std([5.0])["std"] == 0.0
    assert output_stem("table5", "default") == "table5" and output_stem("table5", "quick") == "table5-quick"


def test_dry_run_prints_the_estimate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["reproduce", "table5", "--paper-scale", "--dry-run", "--out", str(tmp_path)]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first.startswith("table5 (paper): 28 units, 0 done; estimated time") and " h " in first
    assert not any(tmp_path.iterdir())
    assert main(["reproduce", "highway", "--dry-run", "--out", str(tmp_path)]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first.startswith("highway (default): 9 units, 0 done; estimated time of the rest on a 2-core CPU, 2 at a")


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["table5", "--quick", "--paper-scale"], "--quick and --paper-scale exclude each other"),
        (["table5", "--seeds", "0", "0"], "--seeds must be distinct integers in [0, 2^32 - 1]"),
        (["table5", "--seeds", "-1"], "--seeds must be distinct integers in [0, 2^32 - 1]"),
        (["highway", "--workers", "0"], "--workers must be >= 1, got 0"),
    ],
)
def test_bad_arguments_are_an_error_line_and_exit_2(
    arguments: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["reproduce", *arguments, "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.startswith(f"armait reproduce: error: {message}")


def test_an_unknown_experiment_is_an_error_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as raised:
        main(["reproduce", "table9"])
    assert raised.value.code == 2
    assert capsys.readouterr().err.startswith("armait reproduce: error: argument name: invalid choice")


def test_atom_attention_sees_only_its_graph_neighbours() -> None:
    """One ATOM layer mixes a token with its k nearest neighbours and itself, never with a farther token."""
    torch.manual_seed(0)
    layer = EdgeAwareGraphAttention(16, 4).eval()
    positions = torch.tensor([[[0.0, 0.0], [0.1, 0.0], [0.0, 0.1], [0.9, 0.9], [1.0, 1.0]]])
    mask = torch.ones(1, 5, dtype=torch.bool)
    neighbours, neighbour_mask = knn_graph(positions, mask, 2)
    ctx = TokenContext(mask=mask, positions=positions, neighbours=neighbours, neighbour_mask=neighbour_mask)
    x = torch.randn(1, 5, 16)
    changed = x.clone()
    changed[0, 4] += 1.0  # token 4 is no neighbour of tokens 0-2
    with torch.no_grad():
        before, after = layer(x, ctx), layer(changed, ctx)
    assert torch.allclose(before[0, :3], after[0, :3])
    assert not torch.allclose(before[0, 3], after[0, 3])


def test_a_case_1_row_says_seed_by_seed_whether_it_beat_hovering() -> None:
    from armait.experiments.control import learned

    row = {"curves": [[{"energy_j": 990.0}, {"energy_j": 900.0}], [{"energy_j": 1001.0}]]}
    assert learned(row, 1000.0) == "no: did not learn in 1 / 2 seeds"
    assert learned(row, 1002.0) == "yes (2 / 2 seeds)"
    assert learned(row, None) == "-"
