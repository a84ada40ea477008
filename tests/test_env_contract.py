"""The contract both armait envs keep (``armait_envs.contract.ArmaitEnv``), checked by the same tests against each
env."""

from __future__ import annotations

import ast
import math
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from armait_envs.contract import EPISODE_ENERGY_KEY, ROW_KEYS, STEP_ENERGY_KEY, ArmaitEnv, evaluate
from armait_envs.data_collection import UavDataCollectionEnv
from armait_envs.mec import UavMecEnv
from armait_envs.mec_baselines import MEC_BASELINES
from armait_envs.params import resolve_params
from armait_envs.solvers import GreedySolver

ROOT = Path(__file__).resolve().parents[1]


def small_data_collection(**kwargs: Any) -> UavDataCollectionEnv:
    return UavDataCollectionEnv(n_devices=12, n_uavs=3, **kwargs)


def small_mec(**kwargs: Any) -> UavMecEnv:
    return UavMecEnv(n_ues=8, n_uavs=2, n_slots=5, **kwargs)


def data_collection_action(env: ArmaitEnv, obs: dict[str, np.ndarray], rng: np.random.Generator) -> Any:
    return int(rng.choice(np.flatnonzero(obs["action_mask"][0])))


def mec_action(env: ArmaitEnv, obs: dict[str, np.ndarray], rng: np.random.Generator) -> Any:
    return rng.uniform(env.action_space.low, env.action_space.high)


ENVS: dict[str, tuple[Callable[..., ArmaitEnv], Callable[..., Any], Callable[[], Any]]] = {
    "data_collection": (small_data_collection, data_collection_action, GreedySolver),
    "mec": (small_mec, mec_action, MEC_BASELINES["greedy_move"]),
}


@pytest.fixture(params=sorted(ENVS))
def case(request: pytest.FixtureRequest) -> tuple[Callable[..., ArmaitEnv], Callable[..., Any], Callable[[], Any]]:
    return ENVS[request.param]


def assert_same_instance(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])


def differs(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    return any(not np.array_equal(a[key], b[key]) for key in a)


def test_is_an_armait_env(case: Any) -> None:
    env = case[0]()
    assert isinstance(env, ArmaitEnv)
    assert env.PLAN_KIND in ("routes", "trajectories")
    assert env.metadata["render_modes"] == ["rgb_array"]


def test_sample_instance_with_and_without_seed(case: Any) -> None:
    env = case[0]()
    assert_same_instance(env.sample_instance(3), env.sample_instance(seed=3))
    assert differs(env.sample_instance(3), env.sample_instance(4))
    # No seed: a fresh random instance each call, valid for the env, and the env's own RNG untouched.
    env.reset(seed=5)
    state = env.np_random.bit_generator.state
    fresh, other = env.sample_instance(), env.sample_instance(None)
    assert differs(fresh, other)
    assert env.np_random.bit_generator.state == state
    assert_same_instance(env.validate_instance(fresh), fresh)


def test_reset_seed_matches_sample_instance(case: Any) -> None:
    env = case[0]()
    env.reset(seed=11)
    assert_same_instance(env._instance, env.sample_instance(11))


def test_reset_with_an_explicit_instance(case: Any) -> None:
    make, act, _ = case
    env, twin = make(), make()
    instance = env.sample_instance(2)
    obs, _ = env.reset(seed=99, options={"instance": instance})
    twin_obs, _ = twin.reset(seed=2)
    for key in obs:
        np.testing.assert_array_equal(obs[key], twin_obs[key])
    assert_same_instance(env._instance, instance)


def test_reset_with_instance_none_draws_from_the_env_rng(case: Any) -> None:
    env, twin = case[0](), case[0]()
    env.reset(seed=6, options={"instance": None})
    twin.reset(seed=6)
    assert_same_instance(env._instance, twin._instance)
    assert_same_instance(env._instance, env.sample_instance(6))


def test_reset_rejects_unknown_options_and_bad_instances(case: Any) -> None:
    env = case[0]()
    with pytest.raises(ValueError, match=re.escape("unknown option key(s) ['starts']")):
        env.reset(options={"starts": 1})
    with pytest.raises(ValueError, match="instance"):
        env.reset(options={"instance": [1, 2, 3]})
    instance = env.sample_instance(0)
    key = next(iter(instance))
    with pytest.raises(ValueError, match=key):
        env.reset(options={"instance": {k: v for k, v in instance.items() if k != key}})


def test_info_energy_keys_every_step_and_at_the_end(case: Any) -> None:
    make, act, _ = case
    env = make()
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=1)
    step_energies, done, info = [], False, {}
    while not done:
        obs, _, terminated, truncated, info = env.step(act(env, obs, rng))
        done = terminated or truncated
        assert isinstance(info[STEP_ENERGY_KEY], float) and info[STEP_ENERGY_KEY] >= 0.0
        assert (EPISODE_ENERGY_KEY in info) == done
        step_energies.append(info[STEP_ENERGY_KEY])
    # Summed here, independently of the env's own running total.
    assert math.fsum(step_energies) == pytest.approx(info[EPISODE_ENERGY_KEY], rel=1e-9)


def test_render_returns_an_rgb_array(case: Any) -> None:
    make, act, _ = case
    env = make(render_mode="rgb_array")
    assert env.render() is None  # nothing to draw before reset
    obs, _ = env.reset(seed=0)
    env.step(act(env, obs, np.random.default_rng(0)))
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.shape[0] > 0 and frame.shape[1] > 0
    assert make().render() is None  # no render mode
    with pytest.raises(ValueError, match="render_mode"):
        make(render_mode="human")


def test_evaluate_gives_rows_with_the_shared_keys(case: Any) -> None:
    make, _, baseline = case
    env = make()
    instances = [env.sample_instance(seed) for seed in (0, 1)]
    row, infos = evaluate(baseline(), env, instances, "baseline", seed=0)
    assert len(infos) == 2 and row["planner"] == "baseline" and row["episodes"] == 2
    assert set(ROW_KEYS) <= row.keys()
    assert {key for key, _, _ in env.ROW_COLUMNS} <= row.keys()
    assert env.ENERGY_COLUMN[0] in row
    assert row["episode_energy_j"] == pytest.approx(np.mean([info[EPISODE_ENERGY_KEY] for info in infos]))
    assert row == env.result_row("baseline", infos)


def test_the_shared_row_keys_agree_between_the_envs() -> None:
    rows = {}
    for name, (make, _, baseline) in ENVS.items():
        env = make()
        rows[name], _ = evaluate(baseline(), env, [env.sample_instance(0)], name, seed=0, label="solver")
    shared = set(rows["data_collection"]) & set(rows["mec"])
    assert shared == {"solver", *ROW_KEYS}


def test_constructors_read_their_params(case: Any) -> None:
    env = case[0]()
    assert {param.name for param in env.PARAMS} <= env.config.keys()
    assert type(env)(**env.config).config == env.config  # a variant is built from the config
    n_uavs = next(param for param in env.PARAMS if param.name == "n_uavs")
    with pytest.raises(ValueError) as raised:
        n_uavs.check(0)
    with pytest.raises(ValueError, match=re.escape(str(raised.value))):  # the same check, through resolve_params
        type(env)(**{**env.config, "n_uavs": 0})
    with pytest.raises(ValueError, match=re.escape(f"unknown {type(env).__name__} parameter(s) ['speed']")):
        resolve_params(type(env).__name__, env.PARAMS, {"speed": 1.0})


def test_no_consumer_tells_the_envs_apart_by_attribute() -> None:
    """No ``hasattr(env, ...)`` (``env``, ``self.env``, ``env.unwrapped``, ...) in the code that consumes the envs."""
    offenders = []
    for folder in ("armait", "envs"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
                if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "hasattr" and node.args:
                    target = ast.unparse(node.args[0])
                    if re.search(r"(^|\.)(env|unwrapped)(\.|$)", target):
                        offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}: hasattr({target}, ...)")
    assert not offenders, "branch on ArmaitEnv.PLAN_KIND instead:\n" + "\n".join(offenders)
