"""Safe config input for the rl-zoo layer (issue 39 items 7 and 12): YAML aliases bounded before any walk,
``-params``/``--env-kwargs`` values parsed as literals instead of eval()'d, ``n_envs`` bounded before the vector env
is built, and a tampered run's ``config.yml``/``args.yml`` (or model) under ``enjoy`` named in its error."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from armait.cli import main
from armait.zoo.experiment import parse_store_dict, run_train
from armait.zoo.hyperparams import MAX_YAML_DEPTH, MAX_YAML_NODES, load_hyperparams, load_yaml

CARTPOLE = {"CartPole-v1": {"n_envs": 1, "n_timesteps": 200, "policy": "MlpPolicy"}}


def alias_bomb(levels: int = 9, width: int = 9) -> str:
    """A ~1 KB rl-zoo config whose ``policy_kwargs`` holds ``levels`` levels of ``width`` aliases each: width**levels
    values once expanded (387 million at 9 x 9)."""
    lines = [f"a0: &a0 [{', '.join(['x'] * width)}]"]
    lines += [f"a{level}: &a{level} [{', '.join([f'*a{level - 1}'] * width)}]" for level in range(1, levels)]
    return "CartPole-v1:\n  n_envs: 1\n  policy: MlpPolicy\n  policy_kwargs:\n" + "".join(f"    {x}\n" for x in lines)


def _train_argv(tmp_path: Path, conf: Path, *extra: str) -> list[str]:
    return ["--algo", "a2c", "--env", "CartPole-v1", "-conf", str(conf), "-f", str(tmp_path / "logs"), *extra]


def _conf(tmp_path: Path, config: dict | str = CARTPOLE) -> Path:
    path = tmp_path / "a2c.yml"
    path.write_text(config if isinstance(config, str) else yaml.safe_dump(config))
    return path


def test_an_alias_bomb_conf_file_is_refused_before_any_walk(tmp_path: Path) -> None:
    bomb = _conf(tmp_path, alias_bomb())
    assert bomb.stat().st_size < 1100
    # before: the literal check walked all 387 million expansions, then rl-zoo printed them (killed at 120 s)
    with pytest.raises(ValueError, match=rf"a2c\.yml: expands to more than {MAX_YAML_NODES:,} values"):
        run_train(_train_argv(tmp_path, bomb))
    with pytest.raises(ValueError, match=r"a2c\.yml: expands to more than"):
        load_hyperparams(bomb)
    assert not (tmp_path / "logs").exists()


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("a: &a [*a]\n", "holds a recursive alias"),
        ("[" * (MAX_YAML_DEPTH + 1) + "]" * (MAX_YAML_DEPTH + 1), f"nested deeper than {MAX_YAML_DEPTH} levels"),
        ("a: &a [[[[[[[[1]]]]]]]]\n" + "".join(f"b{k}: &b{k} [*{'a' if k == 0 else f'b{k - 1}'}]\n" for k in range(60)),
         f"nests deeper than {MAX_YAML_DEPTH} levels through its aliases"),
        ("a: [1, 2\n", "expected ',' or ']'"),
    ],
)  # fmt: skip
def test_load_yaml_refuses_naming_the_file(text: str, words: str) -> None:
    with pytest.raises(ValueError, match="^f.yml: ") as refused:
        load_yaml(text, "f.yml")
    assert words in str(refused.value) and "\n" not in str(refused.value)


def test_ordinary_aliases_and_merges_still_load() -> None:
    text = "base: &base {n_envs: 4, gamma: 0.9}\nrun:\n  <<: *base\n  gamma: 0.99\n"
    assert load_yaml(text, "f.yml") == {"base": {"n_envs": 4, "gamma": 0.9}, "run": {"n_envs": 4, "gamma": 0.99}}


@pytest.mark.parametrize("flag", ["-params", "--env-kwargs", "--eval-env-kwargs"])
def test_command_line_values_are_literals_never_code(flag: str, tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    code = f"n_envs:__import__('pathlib').Path({str(marker)!r}).touch()"
    # before: rl-zoo's StoreDict eval()'d the value, and the file appeared
    with pytest.raises(
        ValueError, match=rf"^{flag} n_envs: calls .*; only dict\(key=literal, \.\.\.\) is allowed.*never code"
    ):
        run_train(_train_argv(tmp_path, _conf(tmp_path), flag, code))
    assert not marker.exists() and not (tmp_path / "logs").exists()


def test_params_class_paths_are_checked_like_the_yaml() -> None:
    assert parse_store_dict(["n_envs:4", "policy_kwargs:dict(net_arch=[8])", "policy:'MlpPolicy'"], "-params") == {
        "n_envs": 4,
        "policy_kwargs": {"net_arch": [8]},
        "policy": "MlpPolicy",
    }
    with pytest.raises(ValueError, match=r"-params 'n_envs': expected key:value"):
        parse_store_dict(["n_envs"], "-params")
    with pytest.raises(ValueError, match=r"-params\.policy: class path 'os\.System' is outside the trusted"):
        run_train(["--algo", "a2c", "--env", "CartPole-v1", "-params", "policy:'os.System'"])


def test_tune_refuses_a_code_value_up_front(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["tune", "--env", "armait/UavMec-v0", "-f", str(tmp_path / "logs"), "--env-kwargs", "n_ues:exit()"]
    assert main(argv) == 2
    assert capsys.readouterr().err.startswith("armait tune: error: --env-kwargs n_ues: calls 'exit'")
    assert not (tmp_path / "logs").exists()


@pytest.mark.parametrize(
    ("config", "params", "words"),
    [
        ({"CartPole-v1": {**CARTPOLE["CartPole-v1"], "n_envs": 10_000_000}}, [], "a2c.yml:CartPole-v1.n_envs"),
        (CARTPOLE, ["-params", "n_envs:100000"], "-params n_envs"),
        ({"CartPole-v1": {**CARTPOLE["CartPole-v1"], "n_envs": "8"}}, [], "a2c.yml:CartPole-v1.n_envs"),
    ],
)
def test_n_envs_is_bounded_before_the_vector_env_is_built(
    config: dict, params: list[str], words: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # before: "Using 10000000 environments", then 3.6 GB and counting
    with pytest.raises(ValueError, match=rf"^{words} must be an integer in \[1, 65,536\], got"):
        run_train(_train_argv(tmp_path, _conf(tmp_path, config), *params))
    assert "Using" not in capsys.readouterr().out


# --------------------------------------------------------------------------------------------- enjoy's run files
def _fake_run(tmp_path: Path, files: dict[str, str]) -> Path:
    """A CartPole A2C run folder as rl-zoo lays it out, with the given files under ``CartPole-v1/`` and a model zip
    that is no zip (it is read only once the run's files have passed)."""
    run = tmp_path / "a2c" / "CartPole-v1_1"
    (run / "CartPole-v1").mkdir(parents=True)
    (run / "CartPole-v1.zip").write_bytes(b"not a zip")
    for name, text in files.items():
        (run / "CartPole-v1" / name).write_text(text)
    return run


ARGS_YML = "!!python/object/apply:collections.OrderedDict\n- - - algo\n    - a2c\n  - - env_kwargs\n    - {0}\n"


@pytest.mark.parametrize(
    ("files", "words"),
    [
        ({"config.yml": "policy: [MlpPolicy\n"}, "config.yml: while parsing"),
        ({"config.yml": "- a\n- b\n"}, "config.yml: expected a mapping, got list"),
        ({"config.yml": "env_kwargs: 5\n"}, "config.yml: env_kwargs must be a mapping of names, got int"),
        ({"config.yml": "env_kwargs: {nope: 1}\n"}, "config.yml: env_kwargs {'nope': 1} do not build CartPole-v1"),
        ({"config.yml": "policy: MlpPolicy\n", "args.yml": "{: ]"}, "args.yml: "),
        ({"config.yml": "policy: MlpPolicy\n", "args.yml": ARGS_YML.format("[1, 2]")}, "args.yml: env_kwargs must be"),
        ({"config.yml": alias_bomb()}, "config.yml: expands to more than"),
        ({"config.yml": "policy: MlpPolicy\n"}, "cannot load the model"),
    ],
)
def test_enjoy_names_the_run_file_that_is_wrong(
    files: dict[str, str], words: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = _fake_run(tmp_path, files)
    # before: "unexpected ScannerError" / AttributeError / TypeError naming neither file (exit 1)
    assert main(["enjoy", "--algo", "a2c", "--env", "CartPole-v1", "-f", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("armait enjoy: error: ") and len(err.splitlines()) == 1, err
    assert words in err and (str(run) in err), err


def test_enjoy_takes_the_command_lines_env_kwargs_from_args_yml(tmp_path: Path) -> None:
    from armait.zoo.enjoy import run_env_kwargs

    run = _fake_run(tmp_path, {"config.yml": "policy: MlpPolicy\n", "args.yml": ARGS_YML.format("{n_devices: 8}")})
    assert run_env_kwargs(run, "CartPole-v1") == ({"n_devices": 8}, run / "CartPole-v1" / "args.yml")
    (run / "CartPole-v1" / "config.yml").write_text("env_kwargs: {n_devices: 6}\n")  # config.yml's win (rl-zoo's rule)
    assert run_env_kwargs(run, "CartPole-v1") == ({"n_devices": 6}, run / "CartPole-v1" / "config.yml")


def test_enjoy_refuses_a_model_of_another_env_by_name(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from stable_baselines3 import A2C

    run = _fake_run(tmp_path, {"config.yml": "policy: MlpPolicy\n"})
    A2C("MlpPolicy", "MountainCar-v0", device="cpu").save(run / "CartPole-v1.zip")  # observes (2,), CartPole (4,)
    assert main(["enjoy", "--algo", "a2c", "--env", "CartPole-v1", "-f", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"the model {run / 'CartPole-v1.zip'} observes (2,), but CartPole-v1" in err and "gives (4,)" in err, err
