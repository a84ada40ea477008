"""Short trainings through train.py (rl-zoo3's trainer) for every (algo, env id) of zoo_configs, and enjoy's plot."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from armait.zoo.enjoy import read_run_config
from armait.zoo.hyperparams import load_hyperparams, parse_literal
from armait.zoo.registry import ZOO_CONFIG_DIR

N_TIMESTEPS = 2000
#: small instances of the armait envs (the env id, and so its YAML section, is the one under test)
SMALL_ENV_KWARGS = {
    "armait/UavDataCollection-v0": ["n_devices:8", "max_devices:8"],
    "armait/UavMec-v0": ["n_ues:10", "n_slots:10"],
}
TINY_MAIT = "policy_kwargs:dict(n_layers=2, attention_ratio=0.5, d_model=32, n_heads=2)"
TINY_MLP = "policy_kwargs:dict(net_arch=[32])"
TINY = {
    "tgrpo": ["n_envs:4", "group_size:2", "n_epochs:1", "batch_size:64"],
    "ppo": ["n_envs:2", "n_steps:64", "batch_size:64", "n_epochs:1"],
    "a2c": ["n_envs:2"],
    "sac": ["learning_starts:200", "train_freq:8", "buffer_size:5000"],
    "ddpg": ["learning_starts:200", "train_freq:8", "buffer_size:5000"],
}
#: the pairs of the default (fast) run; every other pair of zoo_configs runs with -m slow
FAST = {
    ("tgrpo", "armait/UavDataCollection-v0"),
    ("tgrpo", "armait/UavMec-v0"),
    ("ppo", "armait/UavDataCollection-v0"),
    ("a2c", "armait/UavMec-v0"),
    ("sac", "armait/UavMec-v0"),
    ("ddpg", "armait/UavMec-v0"),
}


def _zoo_pairs() -> list:
    pairs = []
    for path in sorted(ZOO_CONFIG_DIR.glob("*.yml")):
        for env_id in load_hyperparams(path):
            marks = () if (path.stem, env_id) in FAST else (pytest.mark.slow,)
            pairs.append(pytest.param(path.stem, env_id, marks=marks, id=f"{path.stem}-{env_id}"))
    return pairs


def train(algo: str, env_id: str, log_folder: Path, *extra: str) -> Path:
    """Run train.py in-process with small overrides and return the run folder."""
    from armait.zoo.experiment import run_train

    section = load_hyperparams(ZOO_CONFIG_DIR / f"{algo}.yml")[env_id]
    params = [*TINY[algo], TINY_MAIT if "MaitPolicy" in section["policy"] else TINY_MLP]
    argv = ["--algo", algo, "--env", env_id, "-n", str(N_TIMESTEPS), "-f", str(log_folder), "--seed", "0"]
    argv += ["--eval-freq", "1000", "--eval-episodes", "1", "--num-threads", "1", "--verbose", "0", "-params", *params]
    if env_id in SMALL_ENV_KWARGS:
        argv += ["--env-kwargs", *SMALL_ENV_KWARGS[env_id]]
    assert run_train([*argv, *extra]) == 0
    (run,) = (log_folder / algo).iterdir()
    return run


@pytest.mark.parametrize(("algo", "env_id"), _zoo_pairs())
def test_short_train(tmp_path: Path, algo: str, env_id: str) -> None:
    from huggingface_sb3 import EnvironmentName
    from rl_zoo3.utils import ALGOS

    run = train(algo, env_id, tmp_path)
    name = str(EnvironmentName(env_id))
    assert run.name == f"{name}_1"
    config = read_run_config(run / name / "config.yml")
    tiny = parse_literal((TINY_MAIT if "MaitPolicy" in str(config["policy"]) else TINY_MLP).split(":", 1)[1])
    assert tiny.items() <= config["policy_kwargs"].items()  # the -params override reached the model
    model = ALGOS[algo].load(str(run / f"{name}.zip"), device="cpu")
    assert model.num_timesteps >= N_TIMESTEPS
    assert (run / "evaluations.npz").is_file()  # rl-zoo's EvalCallback ran through model.predict


def test_default_config_then_enjoy(tmp_path: Path) -> None:
    """`python train.py --algo tgrpo --env armait/UavDataCollection-v0` takes tgrpo.yml by itself; then enjoy."""
    from armait.zoo.enjoy import enjoy
    from armait.zoo.experiment import run_train

    argv = ["--algo", "tgrpo", "--env", "armait/UavDataCollection-v0", "-n", "400", "-f", str(tmp_path)]
    argv += [
        "--eval-freq",
        "-1",
        "--num-threads",
        "1",
        "--verbose",
        "0",
        "--env-kwargs",
        "n_devices:8",
        "max_devices:8",
    ]
    argv += ["-params", "n_envs:8", "group_size:4", TINY_MAIT]
    assert run_train(argv) == 0
    run = tmp_path / "tgrpo" / "armait-UavDataCollection-v0_1"
    config = read_run_config(run / "armait-UavDataCollection-v0" / "config.yml")
    # from zoo_configs/tgrpo.yml: the shipped recipe's settings, and its named architecture under the override
    assert config["n_epochs"] == 1 and config["distinct_first_actions"] is True and config["policy"] == "MaitPolicy"
    policy_kwargs = (
        parse_literal(config["policy_kwargs"]) if isinstance(config["policy_kwargs"], str) else config["policy_kwargs"]
    )
    assert policy_kwargs["n_layers"] == 2 and policy_kwargs["extractor_kwargs"]["node_state"] == "mask"
    assert policy_kwargs["static_node_features"] == 3
    png = enjoy("tgrpo", "armait/UavDataCollection-v0", log_folder=tmp_path, seed=1)
    assert png == run / "trajectory_seed1.png" and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_enjoy_plots_the_continuous_env(tmp_path: Path) -> None:
    from armait.zoo.cli import enjoy_main

    run = train("a2c", "armait/UavMec-v0", tmp_path)
    out = tmp_path / "mec.png"
    assert enjoy_main(["--algo", "a2c", "--env", "armait/UavMec-v0", "-f", str(tmp_path), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and run.is_dir()


def test_unsafe_config_is_refused_before_rl_zoo_evals_it(tmp_path: Path) -> None:
    from armait.zoo.experiment import run_train

    conf = tmp_path / "evil.yml"
    marker = tmp_path / "pwned"
    conf.write_text(
        yaml.safe_dump(
            {
                "CartPole-v1": {
                    "policy": "MlpPolicy",
                    "n_timesteps": 10,
                    "policy_kwargs": f"dict(x=open({str(marker)!r}, 'w'))",
                }
            }
        )
    )
    with pytest.raises(ValueError, match=r"evil\.yml:CartPole-v1\.policy_kwargs"):
        run_train(["--algo", "a2c", "--env", "CartPole-v1", "-conf", str(conf), "-f", str(tmp_path)])
    assert not marker.exists()


def test_yaml_env_kwargs_reach_the_eval_env(tmp_path: Path) -> None:
    """Without --env-kwargs rl-zoo would evaluate on the env's defaults (500 devices vs 8 tokens: a shape error)."""
    from armait.zoo.experiment import run_train
    from armait.zoo.hyperparams import dump_hyperparams

    conf = tmp_path / "a2c.yml"
    section = {"n_envs": 2, "n_timesteps": 200, "policy": "MultiInputPolicy", "policy_kwargs": {"net_arch": [16]}}
    dump_hyperparams(
        conf, {"armait/UavDataCollection-v0": {**section, "env_kwargs": {"n_devices": 8, "max_devices": 8}}}
    )
    argv = ["--algo", "a2c", "--env", "armait/UavDataCollection-v0", "-conf", str(conf), "-f", str(tmp_path)]
    assert run_train([*argv, "--eval-freq", "100", "--eval-episodes", "1", "--num-threads", "1", "--verbose", "0"]) == 0
    assert (tmp_path / "a2c" / "armait-UavDataCollection-v0_1" / "evaluations.npz").is_file()


def test_a_config_without_n_timesteps_names_the_file(tmp_path: Path) -> None:
    import subprocess
    import sys

    from armait.zoo.experiment import run_train

    conf = tmp_path / "short.yml"
    conf.write_text(yaml.safe_dump({"CartPole-v1": {"policy": "MlpPolicy", "n_envs": 1}}))
    argv = ["--algo", "a2c", "--env", "CartPole-v1", "-conf", str(conf), "-f", str(tmp_path / "logs")]
    with pytest.raises(ValueError, match=r"short\.yml: the section for CartPole-v1 has no n_timesteps"):
        run_train(argv)
    assert run_train([*argv, "-n", "64", "--verbose", "0"]) == 0  # -n supplies it
    script = Path(__file__).resolve().parents[1] / "train.py"
    result = subprocess.run([sys.executable, str(script), *argv], capture_output=True, text=True, timeout=300)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "train.py: error: short.yml: the section for CartPole-v1 has no n_timesteps" in result.stderr
