"""Literal-only hyperparameter files, the tgrpo sampler/converter and train.py's argument defaults."""

from __future__ import annotations

import math
from pathlib import Path

import optuna
import pytest
import yaml

from armait.zoo.hyperparams import check_literal, dump_hyperparams, load_hyperparams, parse_literal, resolve_section
from armait.zoo.registry import ZOO_CONFIG_DIR
from armait.zoo.samplers import convert_tgrpo_params, group_size_choices, sample_tgrpo_params

SECTION = {
    "n_envs": 8,
    "n_timesteps": 1e6,
    "policy": "MaitPolicy",
    "learning_rate": 1e-4,
    "normalize": False,
    "policy_kwargs": {"n_layers": 10, "attention_ratio": 0.7, "net_arch": {"pi": [64], "vf": [64]}},
    "env_kwargs": {"n_ues": 100, "name": None, "xy": [[0.0, 1.5], [2.0, -3.0]]},
    "env_wrapper": [{"sb3_contrib.common.wrappers.TimeFeatureWrapper": {"max_steps": 60}}],
}


def test_yaml_round_trip(tmp_path: Path) -> None:
    config = {"armait/UavMec-v0": SECTION, "default": {"policy": "MlpPolicy", "monitor_kwargs": "dict(a=(1, 2))"}}
    path = tmp_path / "sub" / "tgrpo.yml"
    dump_hyperparams(path, config)
    assert load_hyperparams(path) == config
    assert yaml.safe_load(path.read_text()) == config  # plain YAML that rl-zoo's safe_load reads back
    dump_hyperparams(path, load_hyperparams(path))
    assert load_hyperparams(path) == config
    assert [p.name for p in path.parent.iterdir()] == ["tgrpo.yml"]  # no temporary file left behind


def test_refused_dump_leaves_the_old_file(tmp_path: Path) -> None:
    path = tmp_path / "ppo.yml"
    dump_hyperparams(path, {"E": {"n_envs": 1}})
    with pytest.raises(ValueError, match=r"E\.policy_kwargs"):
        dump_hyperparams(path, {"E": {"policy_kwargs": "dict(activation_fn=nn.ReLU)"}})
    assert load_hyperparams(path) == {"E": {"n_envs": 1}}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ppo.yml"]


@pytest.mark.parametrize(
    "text",
    [
        "dict(net_arch=__import__('os').system('touch pwned'))",  # the attack rl-zoo's eval() would run
        "__import__('os').system('touch pwned')",
        "dict(activation_fn=nn.ReLU)",
        "print('x')",
        "dict(a=open('/etc/passwd').read())",
        "[x for x in ().__class__.__base__.__subclasses__()]",
        "dict(n=2**64)",
        "dict(**{'a': 1})",
        "lambda: 0",
    ],
)
def test_eval_safety_refuses_code_in_policy_kwargs(tmp_path: Path, text: str) -> None:
    path = tmp_path / "tgrpo.yml"
    path.write_text(yaml.safe_dump({"armait/UavMec-v0": {"policy": "MaitPolicy", "policy_kwargs": text}}))
    with pytest.raises(ValueError, match=r"tgrpo\.yml\.armait/UavMec-v0\.policy_kwargs"):
        load_hyperparams(path)
    assert not (tmp_path / "pwned").exists()


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("normalize", "dict(norm_obs=eval('1'))"),
        ("monitor_kwargs", "dict(info_keywords=__import__('os'))"),
        ("replay_buffer_class", "HerReplayBuffer"),
        ("policy", "os.system"),
        ("policy", "stable_baselines3.common.utils.set_random_seed"),  # trusted package, but a function
        ("env_wrapper", ["subprocess.Popen"]),
        ("callback", [{"os.system": {"command": "id"}}]),
        ("vec_env_wrapper", {"builtins.Exec": {}}),
    ],
)
def test_eval_safety_refuses_other_evaluated_or_imported_keys(key: str, value: object) -> None:
    with pytest.raises(ValueError, match=rf"cfg\.E\.{key}"):
        check_literal({"E": {key: value}}, where="cfg")


def test_non_literal_python_objects_are_refused() -> None:
    with pytest.raises(ValueError, match=r"E\.policy_kwargs\.activation_fn"):
        check_literal({"E": {"policy_kwargs": {"activation_fn": math.sqrt}}})
    with pytest.raises(ValueError, match=r"E\.n_envs"):
        check_literal({"E": {"n_envs": object()}})
    with pytest.raises(ValueError, match="expected a mapping"):
        check_literal([1, 2])  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "text",
    [
        "dict(n_layers=15, attention_ratio=0.3, d_model=128, net_arch=dict(pi=[64, 64], vf=[64]))",
        "dict(log_std_init=-2.5, ortho_init=False, t=(1, -2), d={'a': None, 1: 'b'})",
        "[1, 2.5, 'x', True, None]",
        "-3",
    ],
)
def test_parse_literal_matches_eval(text: str) -> None:
    assert parse_literal(text, "k") == eval(text)  # eval is the reference: these strings are known-safe


def test_shipped_zoo_configs_are_literal() -> None:
    files = sorted(ZOO_CONFIG_DIR.glob("*.yml"))
    assert {f.stem for f in files} >= {"tgrpo", "ppo", "a2c", "sac", "ddpg"}
    for path in files:
        config = load_hyperparams(path)
        assert config, path


def test_case_study_architectures_in_tgrpo_config() -> None:
    """Case 1: the paper's 10-layer 0.7 stack, in displacement actions with the continuous planner's groups; Case 2:
    the shipped planners' recipe and 6-layer model at N = 100 and
    500 (tests/test_architectures.py checks every config against armait_policies/architectures.yml)."""
    raw = load_hyperparams(ZOO_CONFIG_DIR / "tgrpo.yml")
    config = {env_id: resolve_section(section, env_id) for env_id, section in raw.items()}
    case1, case2 = config["armait/UavMec-v0"], config["armait/UavDataCollection-v0"]
    assert (case1["policy_kwargs"]["n_layers"], case1["policy_kwargs"]["attention_ratio"], case1["group_size"]) == (
        10,
        0.7,
        16,
    )
    assert case1["env_wrapper"] == "armait_envs.mec_actions.DisplacementActions"
    assert (case2["policy_kwargs"]["n_layers"], case2["policy_kwargs"]["attention_ratio"]) == (6, 1.0)
    assert case2["policy_kwargs"]["extractor_kwargs"]["node_state"] == "mask"
    assert case2["policy_kwargs"]["static_node_features"] == 3  # from the env, not the file
    assert case2["env_kwargs"]["n_devices"] == 100
    assert config["armait/UavDataCollection500-v0"]["env_kwargs"]["n_devices"] == 500
    for section in config.values():
        assert section["n_envs"] % section["group_size"] == 0


def test_resolve_section_names_the_architecture_and_lets_an_override_win() -> None:
    section = {"policy": "MaitPolicy", "architecture": "mait-cpu", "policy_kwargs": {"n_layers": 2}}
    resolved = resolve_section(section, "armait/UavDataCollection-v0", "x.yml:dc")
    assert "architecture" not in resolved
    assert resolved["policy_kwargs"]["n_layers"] == 2 and resolved["policy_kwargs"]["d_model"] == 128
    assert resolved["policy_kwargs"]["static_node_features"] == 3
    assert section["policy_kwargs"] == {"n_layers": 2}  # the caller's mapping is left as it was
    text = resolve_section({**section, "policy_kwargs": "dict(n_layers=4)"}, "armait/UavDataCollection-v0")
    assert text["policy_kwargs"]["n_layers"] == 4
    mlp = resolve_section({"policy": "MultiInputPolicy", "n_envs": 2}, "armait/UavMec-v0")
    assert mlp == {"policy": "MultiInputPolicy", "n_envs": 2}  # nothing added to a policy that is not MAIT
    with pytest.raises(ValueError, match=r"x\.yml:dc\.architecture: architecture must be one of \[.*'mait-cpu-6'"):
        resolve_section({**section, "architecture": "mait-99"}, "armait/UavDataCollection-v0", "x.yml:dc")


def test_group_size_choices_are_the_divisors() -> None:
    assert group_size_choices(8) == [2, 4, 8]
    assert group_size_choices(12) == [2, 3, 4, 6, 12]
    assert group_size_choices(7) == [7]
    with pytest.raises(ValueError, match="n_envs"):
        group_size_choices(1)


def test_sampler_space_and_converter() -> None:
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=3), direction="maximize")
    ratios = set()
    for _ in range(40):
        trial = study.ask()
        kwargs = sample_tgrpo_params(trial, n_actions=0, n_envs=12, additional_args={})
        policy = kwargs["policy_kwargs"]
        ratios.add(policy["attention_ratio"])
        assert 12 % kwargs["group_size"] == 0 and kwargs["group_size"] >= 2
        assert policy["attention_ratio"] == round(policy["attention_ratio"], 1)
        assert 1e-5 <= kwargs["learning_rate"] <= 1e-3 and 1e-3 <= kwargs["kl_coef"] <= 0.3
        # the converter alone rebuilds what the trial trained (what --trial-id relies on)
        assert convert_tgrpo_params(trial.params) == kwargs
        study.tell(trial, 0.0)
    assert ratios <= {round(0.1 * i, 1) for i in range(11)} and len(ratios) >= 6


def test_converter_names_missing_parameters() -> None:
    with pytest.raises(ValueError, match="attention_ratio"):
        convert_tgrpo_params({"n_layers": 4})


def test_train_defaults() -> None:
    from armait.zoo.experiment import merge_policy_kwargs, with_defaults

    assert with_defaults([]) == [
        "--algo",
        "tgrpo",
        "--env",
        "armait/UavDataCollection-v0",
        "--conf-file",
        str(ZOO_CONFIG_DIR / "tgrpo.yml"),
    ]
    argv = with_defaults(["--algo", "sac", "--env", "armait/UavMec-v0"])
    assert argv[-2:] == ["--conf-file", str(ZOO_CONFIG_DIR / "sac.yml")]
    assert with_defaults(["--algo", "ppo", "--env", "X", "-conf", "mine.yml"]) == [
        "--algo",
        "ppo",
        "--env",
        "X",
        "-conf",
        "mine.yml",
    ]
    merged = merge_policy_kwargs("dict(n_heads=8, n_layers=15)", {"policy_kwargs": {"n_layers": 4}, "kl_coef": 0.1})
    assert merged == {"policy_kwargs": {"n_heads": 8, "n_layers": 4}, "kl_coef": 0.1}
