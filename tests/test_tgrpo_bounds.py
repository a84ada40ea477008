"""T-GRPO sizes (issue 13): bounded fields fail fast, the rollout buffer is sized by what a round holds, masks are
stored as bool, and none of it changes training."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnv

import armait_envs  # noqa: F401  (registers the armait/ ids)
import sb3_tgrpo.buffers
import sb3_tgrpo.tgrpo
from armait_envs.batched import DataCollectionVecEnv
from sb3_tgrpo import TGRPO
from sb3_tgrpo.buffers import GroupRolloutBuffer, bytes_per_step
from sb3_tgrpo.tgrpo import MAX_BATCH_SIZE, MAX_N_ENVS, MAX_N_EPOCHS, MAX_N_STEPS

pytestmark = pytest.mark.filterwarnings("ignore:n_steps=.*max_episode_steps")

SMALL = dict(policy_kwargs=dict(net_arch=[8]), n_epochs=2, batch_size=32)


class HugeVecEnv(VecEnv):
    """Claims a million sub-envs and allocates nothing: T-GRPO must refuse it before building anything."""

    def __init__(self, num_envs: int) -> None:
        self.render_mode = None
        super().__init__(num_envs, spaces.Box(-1.0, 1.0, (2,), dtype=np.float32), spaces.Discrete(2))

    def reset(self):
        raise AssertionError("T-GRPO must refuse the configuration before resetting")

    def step_async(self, actions):
        raise AssertionError

    def step_wait(self):
        raise AssertionError

    def close(self) -> None:
        return None

    def get_attr(self, attr_name, indices=None):
        raise AttributeError(attr_name)

    def set_attr(self, attr_name, value, indices=None):
        raise AttributeError(attr_name)

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        raise AttributeError(method_name)

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * self.num_envs


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (
            dict(n_steps=10**7),
            f"n_steps=10000000 is invalid for TGRPO: it must be an integer in \\[1, {MAX_N_STEPS}\\]",
        ),
        (dict(n_steps=1e3), "n_steps=1000.0 is invalid"),
        (dict(batch_size=10**9), f"batch_size=1000000000 .* \\[1, {MAX_BATCH_SIZE}\\]"),
        (dict(batch_size=True), "batch_size=True is invalid"),
        (dict(n_epochs=10**6), f"n_epochs=1000000 .* \\[1, {MAX_N_EPOCHS}\\]"),
        (dict(group_size=10**6), f"group_size=1000000 .* \\[1, {MAX_N_ENVS}\\]"),
    ],
)
def test_out_of_bound_sizes_fail_naming_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TGRPO("MlpPolicy", make_vec_env("CartPole-v1", n_envs=4), **{"group_size": 2, **kwargs})


def test_too_many_envs_fail_before_anything_is_built():
    with pytest.raises(ValueError, match=f"n_envs=1000000 .* \\[1, {MAX_N_ENVS}\\]"):
        TGRPO("MlpPolicy", HugeVecEnv(10**6), group_size=2)


def test_a_round_too_big_for_memory_fails_fast_naming_n_steps_and_n_envs():
    """Regression: at N = 20,000 the float32 action_mask alone needed about 12 GiB, allocated at construction."""
    env = DataCollectionVecEnv(16, n_devices=20_000, n_uavs=4)
    with pytest.raises(ValueError, match="n_steps=20005 x n_envs=16 is too large for TGRPO: a round of 20004 steps"):
        TGRPO("MultiInputPolicy", env, group_size=8, n_steps=20_005, **SMALL)


def test_buffer_is_sized_by_the_longest_episode():
    """n_steps = 1000 used to allocate 1000 rows however short the env's episodes are."""
    mec = make_vec_env("armait/UavMec-v0", n_envs=2, env_kwargs=dict(n_ues=4, n_uavs=2, n_slots=5))
    assert TGRPO("MultiInputPolicy", mec, group_size=2, n_steps=1000, **SMALL).rollout_buffer.buffer_size == 5
    dc = DataCollectionVecEnv(2, n_devices=6, n_uavs=2, max_devices=8)
    model = TGRPO("MultiInputPolicy", dc, group_size=2, n_steps=1000, **SMALL)
    assert model.rollout_buffer.buffer_size == 8 + 2 == dc.get_attr("max_episode_length")[0]
    short = make_vec_env("CartPole-v1", n_envs=2, env_kwargs=dict(max_episode_steps=50))
    model = TGRPO("MlpPolicy", short, group_size=2, n_steps=1000, **SMALL)
    assert model.rollout_buffer.buffer_size == 50  # the TimeLimit bounds the round
    model.learn(300)
    model.set_env(make_vec_env("CartPole-v1", n_envs=2, env_kwargs=dict(max_episode_steps=80)))
    assert model.rollout_buffer.buffer_size == 80  # a longer-episode env gets a bigger buffer
    model.learn(300, reset_num_timesteps=False)
    assert model.rollout_buffer.valid.sum(axis=0).max() <= 80
    assert TGRPO("MlpPolicy", short, group_size=2, n_steps=30, **SMALL).rollout_buffer.buffer_size == 30


def test_masks_are_stored_as_bool_and_sampled_exactly():
    env = DataCollectionVecEnv(4, n_devices=30, n_uavs=2)
    model = TGRPO("MultiInputPolicy", env, group_size=2, n_steps=40, seed=0, **SMALL)
    _, callback = model._setup_learn(10_000, None)
    assert model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)
    observations = model.rollout_buffer.observations
    assert observations["action_mask"].dtype == np.bool_ and observations["node_mask"].dtype == np.bool_
    assert observations["nodes"].dtype == np.float32
    # N x M per step, one byte per cell: rows x envs x (max_devices + 1)
    assert observations["action_mask"].nbytes == 32 * 4 * 31
    batch = next(model.rollout_buffer.get(batch_size=None))
    mask = batch.observations["action_mask"]
    assert mask.dtype == th.float32 and set(mask.unique().tolist()) <= {0.0, 1.0}
    valid = model.rollout_buffer.trainable[: model.rollout_buffer.pos]
    stored = observations["action_mask"][: model.rollout_buffer.pos][valid]
    assert th.equal(mask.sum(), th.tensor(float(stored.sum())))
    space = env.observation_space
    assert bytes_per_step(space, env.action_space, False) < bytes_per_step(space, env.action_space, False, False)


def test_a_mask_key_holding_other_values_is_widened_losslessly():
    space = spaces.Dict({"x": spaces.Box(0, 1, (2,)), "action_mask": spaces.Box(0, 1, (3,))})
    buffer = GroupRolloutBuffer(3, space, spaces.Discrete(3), n_envs=2, group_size=2, store_dist_params=False)
    assert buffer.observations["action_mask"].dtype == np.bool_
    for t, mask in enumerate(([1.0, 0.0, 1.0], [0.5, 1.0, 0.0], [0.0, 1.0, 1.0])):
        obs = {"x": np.full((2, 2), t, dtype=np.float32), "action_mask": np.array([mask] * 2, dtype=np.float32)}
        buffer.add(obs, np.zeros(2), None, np.ones(2), np.ones(2, dtype=bool), th.zeros(2), None)
    assert buffer.observations["action_mask"].dtype == np.float32
    np.testing.assert_array_equal(buffer.observations["action_mask"][:, 0], [[1, 0, 1], [0.5, 1, 0], [0, 1, 1]])


def _dc_training(seed: int) -> list[np.ndarray]:
    env = DataCollectionVecEnv(4, n_devices=8, n_uavs=2)
    model = TGRPO(
        "MultiInputPolicy",
        env,
        group_size=2,
        n_steps=11,  # the recipes' n_devices + n_uavs + 1: one row more than a round can take
        batch_size=None,
        n_epochs=1,
        gamma=1.0,
        distinct_first_actions=True,
        loss_aggregation="token",
        seed=seed,
        policy_kwargs=dict(net_arch=[16]),
    )
    model.learn(4 * 10 * 3)
    return [p.detach().clone().numpy() for p in model.policy.parameters()]


def test_same_seed_same_training_and_the_compact_buffer_changes_nothing(monkeypatch):
    first, second = _dc_training(5), _dc_training(5)
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a, b)
    # The layout before issue 13: float32 masks and n_steps rows.
    monkeypatch.setattr(sb3_tgrpo.buffers, "COMPACT_KEYS", ())
    monkeypatch.setattr(sb3_tgrpo.tgrpo, "EPISODE_LENGTH_ATTR", "no_such_attribute")
    for a, b in zip(first, _dc_training(5), strict=True):
        np.testing.assert_array_equal(a, b)
    assert any(not np.array_equal(a, b) for a, b in zip(first, _dc_training(6), strict=True))


def test_the_env_bound_is_honoured_by_the_envs():
    env = gym.make("armait/UavDataCollection-v0", n_devices=5, n_uavs=3, max_devices=7)
    assert env.unwrapped.max_episode_length == 10
    assert gym.make("armait/UavMec-v0", n_ues=3, n_slots=9).unwrapped.max_episode_length == 9
