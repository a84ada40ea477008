"""``--device auto|cpu|cuda`` (armait/devices.py): resolution, refusal before any work, and device-independent
checkpoints of planners moved with ``to(device)``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch as th

from armait import training
from armait.checkpoint_io import read_checkpoint
from armait.checkpoints import load_planner, shipped_path
from armait.cli import main
from armait.devices import resolve_device
from armait.mec_continuous import MecContinuousPlanner, make_continuous_policy
from armait.mec_planner import MecLearnedPlanner, make_mec_policy
from armait.planner import LearnedPlanner, make_policy
from armait.recipes import CPU_POLICY
from armait_envs.data_collection import UavDataCollectionEnv
from armait_envs.mec import UavMecEnv

#: A one-layer policy that trains and plans in well under a second.
TINY_POLICY = {**CPU_POLICY, "d_model": 32, "n_heads": 4, "n_layers": 1}
#: A MAIT stack with a Mamba layer (attention ratio 0.5 over 2 layers), so the SSD scan runs.
TINY_MAMBA = {
    "d_model": 16,
    "n_heads": 2,
    "n_layers": 2,
    "attention_ratio": 0.5,
    "encoder_kwargs": {"mamba_headdim": 16, "chunk_size": 8, "d_state": 8},
}
DC_KWARGS = {"n_devices": 8, "n_uavs": 2}
MEC_KWARGS = {"n_ues": 10, "n_uavs": 2, "n_slots": 4}
#: The sets of ``armait train-planner`` for a run of seconds.
TINY_RUN = ["env.n_devices=6", "env.n_uavs=2", "group_size=4", "n_groups=2", "n_validation=1", "policy.d_model=32"]
TINY_RUN += ["policy.n_heads=4", "policy.n_layers=1"]
needs_cuda = pytest.mark.skipif(not th.cuda.is_available(), reason="needs a CUDA device")


@pytest.fixture
def no_cuda(monkeypatch: pytest.MonkeyPatch) -> None:
    """A machine where torch sees no CUDA device, whatever this one has."""
    monkeypatch.setattr(th.cuda, "is_available", lambda: False)


def tiny_planner() -> LearnedPlanner:
    th.manual_seed(0)
    return LearnedPlanner(make_policy(DC_KWARGS, TINY_POLICY), DC_KWARGS, metadata={"policy_kwargs": TINY_POLICY})


def write_instances(path: Path, n_devices: tuple[int, ...] = (6, 8)) -> None:
    items = []
    for k, n in enumerate(n_devices):
        instance = UavDataCollectionEnv(n_devices=n, n_uavs=2).sample_instance(seed=k)
        items.append({key: value.tolist() for key, value in instance.items()} | {"n_uavs": 2})
    path.write_text(json.dumps(items))


# ---------------------------------------------------------------------------------------------- resolve_device


def test_auto_is_the_cpu_without_cuda_and_cuda_with_it(monkeypatch: pytest.MonkeyPatch, no_cuda: None) -> None:
    assert resolve_device("auto") == "cpu"
    monkeypatch.setattr(th.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == "cuda"
    assert resolve_device("cuda") == "cuda"


def test_cpu_is_always_the_cpu(monkeypatch: pytest.MonkeyPatch) -> None:
    for available in (False, True):
        monkeypatch.setattr(th.cuda, "is_available", lambda available=available: available)
        assert resolve_device("cpu") == "cpu"


def test_cuda_without_a_device_names_the_reason(no_cuda: None) -> None:
    with pytest.raises(ValueError, match=r"^--device cuda: torch .* sees no CUDA device on this machine$"):
        resolve_device("cuda")


def test_a_bad_name_is_named(no_cuda: None) -> None:
    with pytest.raises(ValueError, match=r"--device must be one of auto, cpu, cuda, got 'gpu'"):
        resolve_device("gpu")


# ---------------------------------------------------------------------------------------------- the commands


def test_every_command_with_a_model_takes_device() -> None:
    from armait.cli import build_parser

    commands = build_parser().commands
    for name in ("solve", "train-planner", "run", "demo"):
        assert commands[name].get_default("device") == "auto"
        assert "--device {auto,cpu,cuda}" in commands[name].format_help()


@pytest.mark.parametrize(
    "argv",
    [
        ["solve", "--instances", "in.json", "--planners", "greedy4", "--json", "out.json"],
        ["solve", "--scenario", "mec", "--seeds", "1", "--planners", "hover", "--json", "out.json"],
        ["solve", "--n-devices", "5", "--out", "solve_out"],
        ["train-planner", "--recipe", "dc50-base", "--out", "run", "--timesteps", "1"],
        ["run", "--out", "out", "--qdrant-path", "kb"],
        ["demo", "--out", "out", "--qdrant-path", "kb"],
    ],
    ids=["solve", "solve-mec", "solve-random", "train-planner", "run", "demo"],
)
def test_cuda_without_a_device_is_one_error_line_and_writes_nothing(
    argv: list[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], no_cuda: None
) -> None:
    monkeypatch.chdir(tmp_path)
    write_instances(tmp_path / "in.json")
    assert main([*argv, "--device", "cuda"]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1, err
    assert err.startswith(f"armait {argv[0]}: error: --device cuda: ") and "sees no CUDA device" in err
    assert sorted(path.name for path in tmp_path.iterdir()) == ["in.json"]


def test_solve_on_the_cpu_plans_as_the_planner_does(tmp_path: Path) -> None:
    checkpoint = tiny_planner().save(tmp_path / "tiny.pt")
    write_instances(tmp_path / "in.json")
    out = tmp_path / "out.json"
    argv = ["solve", "--instances", str(tmp_path / "in.json"), "--planners", "learned,greedy4", "--search", "greedy"]
    assert main([*argv, "--checkpoint", str(checkpoint), "--json", str(out), "--device", "cpu"]) == 0
    rows = json.loads(out.read_text())["results"]
    planner = load_planner(checkpoint, "greedy", n_devices=8, device="cpu")
    for row, item in zip(rows, json.loads((tmp_path / "in.json").read_text()), strict=True):
        env = UavDataCollectionEnv(n_devices=len(item["data_mb"]), n_uavs=2)
        instance = {key: np.asarray(item[key]) for key in ("depot_xy", "devices_xy", "data_mb")}
        assert row["learned"]["energy_wh"] == planner.evaluate(env, instance, seed=0)["energy_wh"]


# ---------------------------------------------------------------------------------------------- checkpoints


def test_planners_moved_to_the_cpu_save_the_same_weights(tmp_path: Path) -> None:
    th.manual_seed(0)
    moves = {"n_headings": 4, "distance_fractions": (0.5, 1.0)}
    planners = {
        "learned": tiny_planner(),
        "moves": MecLearnedPlanner(make_mec_policy(MEC_KWARGS, moves, TINY_MAMBA), MEC_KWARGS, moves),
        "continuous": MecContinuousPlanner(make_continuous_policy(MEC_KWARGS, TINY_MAMBA), MEC_KWARGS),
    }
    for name, planner in planners.items():
        original = read_checkpoint(planner.save(tmp_path / f"{name}.pt"))["weights_sha256"]
        assert planner.to("cpu") is planner
        assert read_checkpoint(planner.save(tmp_path / f"{name}-cpu.pt"))["weights_sha256"] == original, name


def test_a_train_planner_run_loads_on_the_cpu(tmp_path: Path) -> None:
    from sb3_tgrpo import TGRPO

    run = tmp_path / "run"
    argv = ["train-planner", "--recipe", "dc50-base", "--out", str(run), "--chunk", "40", "--pyvrp-s", "0.05"]
    assert (
        main([*argv, *[item for s in TINY_RUN for item in ("--set", s)], "--timesteps", "40", "--device", "cpu"]) == 0
    )
    planner = load_planner(run / "planner.pt", "greedy", device="cpu")
    assert planner.policy.device.type == "cpu"
    env = UavDataCollectionEnv(n_devices=6, n_uavs=2)
    assert planner.evaluate(env, env.sample_instance(seed=3), seed=0)["uncollected"] >= 0
    model = TGRPO.load(run / "model.zip", device="cpu")
    assert model.policy.device.type == "cpu"


def test_a_run_carried_as_weights_only_resumes_at_its_step_from_those_weights(tmp_path: Path) -> None:
    """state.json and planner.pt alone (what a run carried between machines keeps): the run goes on at the
    recorded step from those weights, not from the recipe's start, and its curve keeps the earlier points."""
    run = tmp_path / "run"
    argv = ["train-planner", "--recipe", "dc50-base", "--out", str(run), "--chunk", "40", "--pyvrp-s", "0.05"]
    argv += [item for s in TINY_RUN for item in ("--set", s)]
    assert main([*argv, "--timesteps", "40"]) == 0
    first = json.loads((run / "state.json").read_text())
    (run / "model.zip").unlink()
    resumed = {}
    original = training.initial_weights

    def record(policy: object, path: Path) -> None:
        resumed["path"] = path
        original(policy, path)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(training, "initial_weights", record)
        assert main([*argv, "--timesteps", "80"]) == 0
    state = json.loads((run / "state.json").read_text())
    assert resumed["path"] == run / "planner.pt"
    assert state["curve"][:1] == first["curve"] and len(state["curve"]) == 2
    assert first["timesteps"] < state["curve"][1]["timesteps"] == state["timesteps"] <= first["timesteps"] + 80
    assert "warm_start_s" not in first or state["warm_start_s"] == first["warm_start_s"]


# ---------------------------------------------------------------------------------------------- on a GPU


@needs_cuda
def test_a_planner_moved_to_cuda_plans_as_on_the_cpu() -> None:
    env = UavDataCollectionEnv(n_devices=50, n_uavs=4)
    instance = env.sample_instance(seed=5)
    cpu = load_planner(shipped_path("dc50"), "greedy", n_devices=50, device="cpu")
    cuda = load_planner(shipped_path("dc50"), "greedy", n_devices=50, device="cuda")
    assert cuda.policy.device.type == "cuda"
    assert cuda.solve(instance, env, seed=0) == cpu.solve(instance, env, seed=0)
    assert cuda.policy_for(100).device.type == "cuda"  # a copy for more token slots stays on the device


@needs_cuda
def test_a_checkpoint_saved_on_cuda_is_the_cpu_ones(tmp_path: Path) -> None:
    planner = tiny_planner()
    original = read_checkpoint(planner.save(tmp_path / "cpu.pt"))["weights_sha256"]
    payload = read_checkpoint(planner.to("cuda").save(tmp_path / "cuda.pt"))
    assert payload["weights_sha256"] == original
    assert {tensor.device.type for tensor in payload["state_dict"].values()} == {"cpu"}


@needs_cuda
def test_a_mamba_policy_gives_the_same_logits_on_cuda() -> None:
    th.manual_seed(0)
    planner = MecContinuousPlanner(make_continuous_policy(MEC_KWARGS, TINY_MAMBA), MEC_KWARGS, search="mean")
    env = UavMecEnv(**{**MEC_KWARGS, "n_uavs": 1})  # another fleet shape: policy_for builds a copy
    instance = env.sample_instance(seed=2)
    cpu_energy = planner.evaluate(env, instance, seed=0)["episode_energy_j"]
    obs, _ = env.reset(options={"instance": instance})
    cpu_policy = planner.policy_for(env)
    cpu_mean = cpu_policy.get_distribution(cpu_policy.obs_to_tensor(obs)[0]).mode()
    planner.to("cuda")
    cuda_policy = planner.policy_for(env)
    assert cuda_policy.device.type == "cuda"
    cuda_mean = cuda_policy.get_distribution(cuda_policy.obs_to_tensor(obs)[0]).mode()
    th.testing.assert_close(cuda_mean.cpu(), cpu_mean, rtol=1e-3, atol=1e-4)
    assert planner.evaluate(env, instance, seed=0)["episode_energy_j"] == pytest.approx(cpu_energy, rel=1e-4)
