"""Hostile and careless env inputs (issue 13): observations stay in their space, bad dtypes and actions are refused or
counted, a finished episode cannot be stepped, extreme MEC constants fail loudly, and counts have upper bounds."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from armait_envs.batched import DataCollectionVecEnv
from armait_envs.data_collection import UavDataCollectionEnv
from armait_envs.mec import UavMecEnv
from armait_envs.params import MAX_DEVICES, MAX_SLOTS, MAX_UAVS, MAX_UES, MAX_VEC_CELLS, MAX_VEC_ENVS

CONSTRUCTIONS = ("sequential", "parallel")
DOCS = Path(__file__).resolve().parents[1] / "docs"


def two_devices(data_mb: list[float]) -> dict[str, np.ndarray]:
    return {
        "depot_xy": np.array([500.0, 500.0]),
        "devices_xy": np.array([[520.0, 500.0], [500.0, 540.0]]),
        "data_mb": np.array(data_mb),
    }


def masked_action(obs: dict[str, np.ndarray], rng: np.random.Generator, p_invalid: float) -> np.ndarray:
    """A random allowed stop per observed UAV; with probability ``p_invalid`` a forbidden or out-of-range one."""
    action = []
    for row in obs["action_mask"]:
        if rng.random() < p_invalid:
            action.append(int(rng.integers(0, len(row) + 3)))
        else:
            action.append(int(rng.choice(np.flatnonzero(row))))
    return np.array(action)


# --- observations stay in their space (hypothesis) ---------------------------------------------------------------


@st.composite
def data_collection_cases(draw):
    max_devices = draw(st.integers(1, 8))
    n = draw(st.integers(1, max_devices))
    area = draw(st.sampled_from([50.0, 1000.0]))
    coordinate = st.floats(0.0, area, allow_nan=False)
    # Data beyond data_mb_high (1.5 MB) and beyond the storage are valid instances too: they must stay observable.
    data = st.one_of(st.floats(1e-3, 1.5), st.floats(1.5, 400.0), st.floats(1e3, 1e9))
    instance = {
        "depot_xy": np.array([draw(coordinate), draw(coordinate)]),
        "devices_xy": np.array([[draw(coordinate), draw(coordinate)] for _ in range(n)]),
        "data_mb": np.array([draw(data) for _ in range(n)]),
    }
    kwargs = {
        "n_devices": max_devices,
        "max_devices": max_devices,
        "n_uavs": draw(st.integers(1, 3)),
        "area_m": area,
        "storage_mb": draw(st.sampled_from([2.0, 150.0])),
        "battery_mah": draw(st.sampled_from([20.0, 2550.0])),
    }
    return kwargs, instance, draw(st.integers(0, 2**16)), draw(st.sampled_from(CONSTRUCTIONS))


@settings(max_examples=50, deadline=None)
@given(data_collection_cases())
def test_data_collection_observations_stay_in_their_space(case):
    kwargs, instance, seed, construction = case
    env = UavDataCollectionEnv(construction=construction, **kwargs)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(options={"instance": instance})
    assert env.observation_space.contains(obs)
    batched = DataCollectionVecEnv(1, **kwargs) if construction == "sequential" else None
    if batched is not None:
        batched.set_options({"instance": instance})
        for key, value in batched.reset().items():
            np.testing.assert_array_equal(value[0], obs[key], err_msg=key)
    terminated, steps = False, 0
    while not terminated:
        action = masked_action(obs, rng, p_invalid=0.1)
        obs, reward, terminated, truncated, _ = env.step(action)
        steps += 1
        assert env.observation_space.contains(obs) and math.isfinite(reward) and not truncated
        if batched is not None:
            vec_obs, vec_reward, done, infos = batched.step(action)
            seen = infos[0]["terminal_observation"] if done[0] else {k: v[0] for k, v in vec_obs.items()}
            for key, value in seen.items():
                np.testing.assert_array_equal(value, obs[key], err_msg=key)
            assert vec_reward[0] == np.float32(reward) and done[0] == terminated
    assert steps <= env.max_episode_length


@st.composite
def mec_cases(draw):
    max_ues, n_uavs, n_slots = draw(st.integers(1, 6)), draw(st.integers(1, 3)), draw(st.integers(1, 4))
    n = draw(st.integers(1, max_ues))
    xy = st.floats(0.0, 400.0, allow_nan=False)
    # Explicit traces may exceed the configured ranges (the observation's two task features are unbounded above).
    kb, cycles = st.floats(0.0, 1e4), st.floats(0.0, 1e11)
    instance = {
        "ue_xy": np.array([[draw(xy), draw(xy)] for _ in range(n)]),
        "uav_xy": np.array([[draw(xy), draw(xy)] for _ in range(n_uavs)]),
        "task_kb": np.array([[draw(kb) for _ in range(n)] for _ in range(n_slots)]),
        "task_cycles": np.array([[draw(cycles) for _ in range(n)] for _ in range(n_slots)]),
    }
    kwargs = {"n_ues": max_ues, "max_ues": max_ues, "n_uavs": n_uavs, "n_slots": n_slots}
    return kwargs, instance, draw(st.integers(0, 2**16))


@settings(max_examples=50, deadline=None)
@given(mec_cases())
def test_mec_observations_stay_in_their_space(case):
    kwargs, instance, seed = case
    env = UavMecEnv(**kwargs)
    env.action_space.seed(seed)
    obs, _ = env.reset(options={"instance": instance})
    assert env.observation_space.contains(obs)
    for _ in range(env.max_episode_length):
        obs, reward, terminated, _, _ = env.step(env.action_space.sample() * 1.5)  # some out of the Box: clipped
        assert env.observation_space.contains(obs) and math.isfinite(reward)
    assert terminated


@pytest.mark.parametrize("construction", CONSTRUCTIONS)
def test_data_above_data_mb_high_saturates_the_feature(construction):
    """Regression: data_mb = 1e6 MB gave obs['nodes'][:, 2] = 666,666 in a Box[0, 1]."""
    env = UavDataCollectionEnv(n_devices=2, n_uavs=1, construction=construction)
    obs, _ = env.reset(options={"instance": two_devices([1e6, 0.75])})
    assert env.observation_space.contains(obs)
    assert obs["nodes"][:, 2].tolist() == [1.0, 0.5]
    assert obs["action_mask"][0].tolist() == [1.0 if construction == "parallel" else 0.0, 0.0, 1.0]
    batched = DataCollectionVecEnv(1, n_devices=2, n_uavs=1)
    batched.set_options({"instance": two_devices([1e6, 0.75])})
    assert batched.reset()["nodes"][0, :, 2].tolist() == [1.0, 0.5]


# --- instance dtypes ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("key", "value", "fragment"),
    [
        ("devices_xy", np.array([[520.0 + 1j, 500.0], [500.0, 540.0]]), "must be real, got complex"),
        ("devices_xy", np.array([[520.0 + 0j, 500.0], [500.0, 540.0]]), "must be real, got complex"),
        ("data_mb", [1.0 + 0j, 2.0], "must be real, got complex"),
        ("data_mb", ["1.0", "2.0"], "must be a numeric array, got dtype <U3"),
        ("data_mb", [True, True], "must be a numeric array, got dtype bool"),
        ("data_mb", np.array([1.0, None], dtype=object), "must hold real numbers only, got None"),
        ("depot_xy", np.array([500.0, "500"], dtype=object), "must hold real numbers only, got '500'"),
    ],
)
def test_data_collection_rejects_non_real_instance_arrays(key, value, fragment):
    env = UavDataCollectionEnv(n_devices=2, n_uavs=1)
    with pytest.raises(ValueError, match=f"instance\\['{key}'\\] {fragment}"):
        env.reset(options={"instance": {**two_devices([1.0, 1.0]), key: value}})


@pytest.mark.parametrize("key", ["ue_xy", "uav_xy", "task_kb", "task_cycles"])
def test_mec_rejects_complex_instance_arrays(key):
    env = UavMecEnv(n_ues=3, n_uavs=2, n_slots=2)
    instance = env.sample_instance(0)
    with pytest.raises(ValueError, match=f"instance\\['{key}'\\] must be real"):
        env.reset(options={"instance": {**instance, key: instance[key] + 0j}})


def test_a_boolean_among_numbers_is_refused_not_cast():
    """Regression: numpy casts ``[True, 2.0]`` to ``[1.0, 2.0]`` before the dtype is seen."""
    env = UavDataCollectionEnv(n_devices=2, n_uavs=1)
    with pytest.raises(ValueError, match="instance\\['data_mb'\\] must hold real numbers only, got True"):
        env.reset(options={"instance": {**two_devices([1.0, 1.0]), "data_mb": [True, 2.0]}})


# --- actions --------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("action", "fragment"),
    [
        (np.array([[0.5 + 1j, 10.0], [0.0, 10.0]]), "must be real, got complex"),
        (np.array([[0.5 + 0j, 10.0], [0.0, 10.0]]), "must be real, got complex"),
        ([[True, 10.0], [0.0, 10.0]], "must hold real numbers only, got True"),
        ([["0.5", "10"], ["0", "10"]], "must be a numeric array"),
    ],
    ids=["complex", "complex-zero-imaginary", "bool", "str"],
)
def test_mec_refuses_actions_that_are_not_real_numbers(action, fragment):
    """Regression: a complex action lost its imaginary part (with a ComplexWarning) and the UAVs flew."""
    env = UavMecEnv(n_ues=3, n_uavs=2, n_slots=2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=f"action {fragment}"):
        env.step(action)


NOT_A_STOP = [1.5, float("nan"), float("inf"), "1", "abc", b"1", True, np.True_, None, 1 + 0j, -1, 3, 2**70]


@pytest.mark.parametrize("construction", CONSTRUCTIONS)
@pytest.mark.parametrize("entry", NOT_A_STOP, ids=repr)
def test_actions_that_name_no_stop_are_invalid_not_truncated(construction, entry):
    """Regression: True was taken as stop 1 and 1 + 0j truncated to it (with a ComplexWarning)."""
    env = UavDataCollectionEnv(n_devices=2, n_uavs=1, construction=construction)
    env.reset(options={"instance": two_devices([1.0, 1.0])})
    _, _, _, _, info = env.step(np.array([entry], dtype=object))
    assert info["invalid_actions"] == 1 and env.collected.sum() == 0


@pytest.mark.parametrize("construction", CONSTRUCTIONS)
@pytest.mark.parametrize("entry", [1, 1.0, np.float32(1.0), np.int8(1), np.uint64(1)], ids=repr)
def test_integral_actions_name_their_stop(construction, entry):
    env = UavDataCollectionEnv(n_devices=2, n_uavs=1, construction=construction)
    env.reset(options={"instance": two_devices([1.0, 1.0])})
    _, _, _, _, info = env.step(np.array([entry], dtype=object))
    assert info["invalid_actions"] == 0 and env.collected.tolist() == [True, False]


@pytest.mark.parametrize(
    "actions",
    [
        np.array([True, False, True]),
        np.array([1.0, 1.5, np.nan]),
        np.array(["1", "2", "x"]),
        np.array([1 + 0j, 2, 1]),
        np.array([1, None, "2"], dtype=object),
    ],
    ids=["bool", "float", "str", "complex", "object"],
)
def test_batched_env_counts_bad_actions_as_the_single_env(actions):
    kwargs = {"n_devices": 4, "n_uavs": 2}
    batched = DataCollectionVecEnv(3, **kwargs)
    reference = DummyVecEnv([lambda: Monitor(UavDataCollectionEnv(**kwargs)) for _ in range(3)])
    batched.seed(1)
    reference.seed(1)
    batched.reset(), reference.reset()
    _, _, _, info_b = batched.step(actions)
    _, _, _, info_r = reference.step(actions)
    assert [i["invalid_actions"] for i in info_b] == [i["invalid_actions"] for i in info_r]
    assert sum(i["invalid_actions"] for i in info_b) >= 2
    np.testing.assert_array_equal(batched.collected, [env.unwrapped.collected for env in reference.envs])


# --- stepping a finished episode ------------------------------------------------------------------------------------


@pytest.mark.parametrize("construction", CONSTRUCTIONS)
def test_step_after_the_end_raises_instead_of_charging_again(construction):
    """Regression: parallel mode charged the uncollected penalty again; sequential mode raised an IndexError."""
    env = UavDataCollectionEnv(n_devices=2, n_uavs=1, storage_mb=1.0, construction=construction)
    env.reset(options={"instance": two_devices([1.0, 1.0])})
    _, _, terminated, _, _ = env.step(1)  # the only UAV is full after one device: it must go home
    _, _, terminated, _, info = env.step(0)
    assert terminated and info["uncollected"] == 1
    summary = env.episode_summary()
    for action in (0, 2):
        with pytest.raises(RuntimeError, match="episode has ended; call reset"):
            env.step(action)
    assert env.episode_summary() == summary  # nothing was charged or moved
    obs, _ = env.reset(seed=0)
    env.step(masked_action(obs, np.random.default_rng(0), 0.0))  # a reset makes it steppable again


def test_batched_env_refuses_a_step_before_reset_and_auto_resets_after_done():
    env = DataCollectionVecEnv(2, n_devices=2, n_uavs=1)
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(2, dtype=np.int64))
    env.reset()
    finished = 0
    for _ in range(8):  # stop 1 then forbidden repeats (returns) end episodes; finished sub-envs reset themselves
        _, _, done, infos = env.step(np.ones(2, dtype=np.int64))
        finished += int(done.sum())
        assert all(
            "episode" in info and "terminal_observation" in info for info, d in zip(infos, done, strict=True) if d
        )
    assert finished >= 2


# --- extreme MEC constants ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "fragments"),
    [
        ({"kappa": 1e300}, ["local energy", "kappa=1e+300"]),  # was a silent NaN reward
        ({"task_cycles_high": 1e200}, ["task_cycles_high=1e+200"]),  # was a raw OverflowError
        ({"noise_dbm": 1e5}, ["noise power", "noise_dbm=100000.0"]),  # was a raw OverflowError
        ({"noise_dbm": -1e5}, ["underflows", "noise_dbm=-100000.0"]),  # was a ZeroDivisionError
        ({"g0": 1e300, "antenna_gain": 1e300}, ["alpha", "g0=1e+300"]),
        ({"altitude": 1e300, "theta_max": math.pi / 2}, ["coverage radius", "altitude=1e+300"]),
        ({"bandwidth": 1e308, "altitude": 1e-150}, ["uplink rate", "bandwidth=1e+308"]),
        ({"task_kb_high": 1e307}, ["bits", "task_kb_high=1e+307"]),
        ({"t_max": 1e-300}, ["T^(1-v)", "t_max=1e-300"]),
        ({"d_max": 1e300, "t_max": 1e-10}, ["top speed", "d_max=1e+300"]),
        ({"d_max": 1e200, "blade_profile_power": 0.0}, ["propulsion", "blade_profile_power=0.0"]),
        ({"reward_scale": 1e-320}, ["reward bound", "reward_scale=1e-320"]),
        ({"boundary_penalty": 1e308}, ["episode's energy", "n_slots=60"]),
    ],
)
def test_extreme_mec_constants_name_the_parameter(kwargs, fragments):
    with pytest.raises(ValueError) as error:
        UavMecEnv(**kwargs)
    for fragment in fragments:
        assert fragment in str(error.value)


def test_mec_instance_beyond_the_ranges_and_step_backstop():
    env = UavMecEnv(n_ues=3, n_uavs=2, n_slots=2)
    instance = env.sample_instance(0)
    with pytest.raises(ValueError, match=r"instance\['task_cycles'\] max 1e\+200"):
        env.reset(options={"instance": {**instance, "task_cycles": np.full((2, 3), 1e200)}})
    with pytest.raises(ValueError, match=r"instance\['task_kb'\] max"):
        env.reset(options={"instance": {**instance, "task_kb": np.full((2, 3), 1e306)}})
    env.reset(options={"instance": instance})
    env.reward_scale = 1e-320  # a path the constructor's bounds missed: step must not return inf or NaN
    with pytest.raises(ValueError, match="reward is -inf .*reward_scale=1e-320"):
        env.step(np.zeros((2, 2)))


# --- count bounds ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("make", "fragment"),
    [
        (lambda: UavDataCollectionEnv(n_devices=3, max_devices=1e12), f"max_devices must be <= {MAX_DEVICES}"),
        (lambda: UavDataCollectionEnv(n_devices=10**9), f"n_devices must be <= {MAX_DEVICES}"),
        (lambda: UavDataCollectionEnv(n_devices=3, n_uavs=10**6), f"n_uavs must be <= {MAX_UAVS}"),
        (lambda: UavMecEnv(n_ues=10**9), f"n_ues must be <= {MAX_UES}"),
        (lambda: UavMecEnv(n_ues=3, max_ues=10**12), f"max_ues must be <= {MAX_UES}"),
        (lambda: UavMecEnv(n_slots=10**9), f"n_slots must be <= {MAX_SLOTS}"),
        (lambda: UavMecEnv(n_uavs=10**6), f"n_uavs must be <= {MAX_UAVS}"),
        (lambda: DataCollectionVecEnv(10**9, n_devices=3), f"n_envs must be an integer in \\[1, {MAX_VEC_ENVS}\\]"),
        (lambda: DataCollectionVecEnv(MAX_VEC_ENVS, n_devices=1000), f"exceeds the .* bound of {MAX_VEC_CELLS}"),
    ],
)
def test_counts_above_their_bound_fail_before_allocating(make, fragment):
    """Regression: max_devices=1e12 died with "Unable to allocate 3.64 TiB" (a MemoryError, not a ValueError)."""
    with pytest.raises(ValueError, match=fragment):
        make()


def test_count_bounds_are_in_the_docs():
    tables = {UavDataCollectionEnv: (DOCS / "envs.md").read_text(), UavMecEnv: (DOCS / "mec.md").read_text()}
    for env_class, text in tables.items():
        for param in env_class.PARAMS:
            if param.high is not None and param.integer:
                row = next(line for line in text.splitlines() if line.startswith(f"| `{param.name}` |"))
                assert f"[1, {param.high:g}]" in row, (env_class.__name__, param.name)
