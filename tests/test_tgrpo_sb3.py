"""T-GRPO as an SB3 algorithm: group sharing, masking, errors, callbacks, logging, save/load, vec envs."""

from __future__ import annotations

import csv

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.torch_layers import CombinedExtractor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv
from test_tgrpo_learning import MaskedAssignmentEnv

from sb3_tgrpo import TGRPO, GroupRolloutBuffer
from sb3_tgrpo.policies import CriticFreePolicy

pytestmark = pytest.mark.filterwarnings("ignore:n_steps=.*max_episode_steps")

SMALL = dict(policy_kwargs=dict(net_arch=[16]), n_epochs=2, batch_size=64)


def _collect_round(model: TGRPO) -> None:
    _, callback = model._setup_learn(10_000, None)
    assert model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)


def _first_obs(model: TGRPO) -> np.ndarray:
    observations = model.rollout_buffer.observations
    return observations[0] if not isinstance(observations, dict) else observations["slot_values"][0]


class UnseededStartEnv(gym.Env):
    """Ignores the reset seed: its start comes from a generator it never reseeds."""

    observation_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
    action_space = spaces.Discrete(2)

    def __init__(self):
        self._rng = np.random.default_rng()

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self._rng.uniform(-1, 1, 2).astype(np.float32), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, True, False, {}


# --- group sampling (eq. 21) -------------------------------------------------------------------------------------


@pytest.mark.parametrize("vec_env_cls", [DummyVecEnv, SubprocVecEnv])
def test_group_members_share_their_initial_state(vec_env_cls) -> None:
    env = make_vec_env("CartPole-v1", n_envs=6, seed=0, vec_env_cls=vec_env_cls)
    try:
        model = TGRPO("MlpPolicy", env, group_size=3, n_steps=50, seed=1, **SMALL)
        _collect_round(model)
        first = _first_obs(model)
        for group in first.reshape(2, 3, -1):
            assert all(np.array_equal(group[0], member) for member in group[1:])
        assert not np.array_equal(first[0], first[3])  # the two groups start apart
        second_round_start = first.copy()
        _collect_round(model)
        assert not np.array_equal(_first_obs(model)[0], second_round_start[0])  # a fresh start per round
        # the members then diverge: actions are sampled independently
        assert not np.array_equal(model.rollout_buffer.actions[:, 0], model.rollout_buffer.actions[:, 1])
    finally:
        env.close()


def test_fixed_start_repeats_one_initial_state() -> None:
    model = TGRPO("MlpPolicy", make_vec_env("CartPole-v1", n_envs=4, seed=0), group_size=2, fixed_start=7, **SMALL)
    _collect_round(model)
    start = _first_obs(model).copy()
    _collect_round(model)
    np.testing.assert_array_equal(_first_obs(model), start)
    assert all(np.array_equal(start[0], row) for row in start)
    reference, _ = gym.make("CartPole-v1").reset(seed=7)
    np.testing.assert_array_equal(start[0], reference)


def test_steps_after_the_first_done_are_masked_and_not_logged() -> None:
    model = TGRPO("MlpPolicy", make_vec_env("CartPole-v1", n_envs=4, seed=0), group_size=2, n_steps=500, **SMALL)
    _collect_round(model)
    buffer = model.rollout_buffer
    lengths = buffer.valid.sum(axis=0)
    assert np.all(buffer.valid == (np.arange(buffer.buffer_size)[:, None] < lengths[None, :]))
    assert buffer.pos == lengths.max()  # the round stops when the last env finished
    # exactly one logged episode per env: the one that started at the shared start, with the valid length
    assert sorted(info["l"] for info in model.ep_info_buffer) == sorted(lengths.tolist())


def test_num_timesteps_counts_every_sub_env_step() -> None:
    class CountSteps(BaseCallback):
        def _on_step(self) -> bool:
            return True

    counter = CountSteps()
    model = TGRPO("MlpPolicy", make_vec_env("CartPole-v1", n_envs=4, seed=0), group_size=2, n_steps=100, **SMALL)
    model.learn(600, callback=counter)
    assert model.num_timesteps == 4 * counter.n_calls >= 600
    model.learn(200, reset_num_timesteps=False, callback=counter)
    assert model.num_timesteps == 4 * counter.n_calls >= 800


# --- masks and policies --------------------------------------------------------------------------------------------


def test_critic_free_policy_has_no_value_parameters() -> None:
    model = TGRPO("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), group_size=2, **SMALL)
    names = [name for name, _ in model.policy.named_parameters()]
    assert not any("value" in name for name in names)
    n_actor = (4 * 16 + 16) + (16 * 2 + 2)
    assert sum(p.numel() for p in model.policy.parameters()) == n_actor
    obs = th.zeros((3, 4))
    actions, values, log_prob = model.policy(obs)
    assert actions.shape == (3,) and th.all(values == 0) and values.shape == (3, 1)
    assert th.all(model.policy.predict_values(obs) == 0)


def test_policy_rejects_a_critic_branch() -> None:
    with pytest.raises(ValueError, match=r"net_arch\['vf'\]"):
        TGRPO(
            "MlpPolicy", make_vec_env("CartPole-v1", n_envs=2), group_size=2, policy_kwargs=dict(net_arch=dict(vf=[8]))
        )


def test_masked_actions_are_never_chosen_by_predict_or_training() -> None:
    env = make_vec_env(MaskedAssignmentEnv, n_envs=4, seed=0)
    model = TGRPO("MultiInputPolicy", env, group_size=2, n_steps=8, seed=0, **SMALL)
    model.learn(200)
    raw = MaskedAssignmentEnv()
    for seed in range(30):
        obs, _ = raw.reset(seed=seed)
        for deterministic in (True, False):
            action, _ = model.predict(obs, deterministic=deterministic)
            assert np.all(obs["action_mask"][np.arange(2), action] == 1.0)
    picked = np.take_along_axis(
        model.rollout_buffer.observations["action_mask"], model.rollout_buffer.actions.astype(int)[..., None], -1
    )
    assert np.all(picked[model.rollout_buffer.valid] == 1.0)


def test_box_actions_are_squashed_into_the_bounds() -> None:
    model = TGRPO("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=2, seed=0), group_size=2, **SMALL)
    with th.no_grad():
        model.policy.log_std.fill_(2.0)  # wide pre-squash Gaussian: tanh saturates
    obs = np.random.default_rng(0).normal(size=(200, 3)).astype(np.float32)
    actions, _ = model.predict(obs)
    assert actions.min() >= -2.0 and actions.max() <= 2.0 and actions.max() - actions.min() > 3.5
    assert model.policy.squash_output


def test_mask_size_mismatch_is_a_value_error() -> None:
    space = spaces.Dict({"x": spaces.Box(0, 1, (2,)), "action_mask": spaces.Box(0, 1, (4,))})
    with pytest.raises(ValueError, match="action_mask"):
        CriticFreePolicy(space, spaces.Discrete(3), lambda _: 1e-3, features_extractor_class=CombinedExtractor)


# --- construction errors -------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("n_envs", "kwargs", "match"),
    [
        (6, dict(group_size=4), "n_envs=6 is not a multiple of group_size=4"),
        (4, dict(group_size=1), "group_size=1"),
        (4, dict(group_size=2, loss_aggregation="mean"), "loss_aggregation='mean'"),
        (4, dict(group_size=2, kl_estimator="k2"), "kl_estimator='k2'"),
        (4, dict(group_size=2, kl_coef=-1.0), "kl_coef=-1.0"),
        (4, dict(group_size=2, std_delta=0.0), "std_delta=0.0"),
        (4, dict(group_size=2, batch_size=0), "batch_size=0"),
    ],
)
def test_construction_errors(n_envs: int, kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        TGRPO("MlpPolicy", make_vec_env("CartPole-v1", n_envs=n_envs), **kwargs)


def test_single_env_id_is_rejected() -> None:
    with pytest.raises(ValueError, match="n_envs=1 is not a multiple of group_size=4"):
        TGRPO("MlpPolicy", "CartPole-v1")


def test_env_without_shared_start_is_rejected() -> None:
    with pytest.raises(ValueError, match="cannot honour a shared start"):
        TGRPO("MlpPolicy", DummyVecEnv([UnseededStartEnv] * 2), group_size=2)
    # the check can be turned off for members that see one start in different forms, and only with a bool
    TGRPO("MlpPolicy", DummyVecEnv([UnseededStartEnv] * 2), group_size=2, check_shared_start=False)
    with pytest.raises(ValueError, match="check_shared_start='no' is invalid"):
        TGRPO("MlpPolicy", DummyVecEnv([UnseededStartEnv] * 2), group_size=2, check_shared_start="no")


# --- SB3 integration ----------------------------------------------------------------------------------------------


def test_logger_keys(tmp_path) -> None:
    model = TGRPO("MlpPolicy", make_vec_env("CartPole-v1", n_envs=4, seed=0), group_size=2, n_steps=100, **SMALL)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(1200)
    with open(tmp_path / "progress.csv") as handle:
        keys = set(next(csv.reader(handle)))
    # PPO's keys, less the critic's (value_loss, explained_variance), plus T-GRPO's own
    expected = {
        "rollout/ep_rew_mean", "rollout/ep_len_mean", "time/fps", "time/iterations", "time/time_elapsed",
        "time/total_timesteps", "train/entropy_loss", "train/policy_gradient_loss", "train/approx_kl",
        "train/clip_fraction", "train/loss", "train/n_updates", "train/clip_range", "train/learning_rate",
        "train/kl", "train/group_return_std",
    }  # fmt: skip
    assert expected <= keys
    model_box = TGRPO("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=2, seed=0), group_size=2, n_steps=20, **SMALL)
    model_box.set_logger(configure(str(tmp_path / "box"), ["csv"]))
    model_box.learn(100)
    with open(tmp_path / "box" / "progress.csv") as handle:
        assert "train/std" in next(csv.reader(handle))


def test_callbacks_and_progress_bar(tmp_path) -> None:
    env = make_vec_env("CartPole-v1", n_envs=4, seed=0)
    eval_callback = EvalCallback(
        make_vec_env("CartPole-v1", n_envs=1, seed=5), eval_freq=50, n_eval_episodes=2, log_path=str(tmp_path)
    )
    checkpoint = CheckpointCallback(save_freq=100, save_path=str(tmp_path / "ckpt"), name_prefix="tgrpo")
    model = TGRPO("MlpPolicy", env, group_size=2, n_steps=100, **SMALL)
    model.learn(1000, callback=[eval_callback, checkpoint], progress_bar=True)
    assert eval_callback.n_calls * 4 == model.num_timesteps and len(eval_callback.evaluations_results) >= 2
    checkpoints = sorted((tmp_path / "ckpt").glob("tgrpo_*_steps.zip"))
    assert checkpoints
    TGRPO.load(checkpoints[-1], env=env).learn(100)


@pytest.mark.parametrize(
    ("env_id", "policy", "n_steps"),
    [("CartPole-v1", "MlpPolicy", 100), ("Pendulum-v1", "MlpPolicy", 20), (MaskedAssignmentEnv, "MultiInputPolicy", 8)],
)
def test_save_load_gives_identical_deterministic_actions(tmp_path, env_id, policy: str, n_steps: int) -> None:
    env = make_vec_env(env_id, n_envs=4, seed=0)
    model = TGRPO(policy, env, group_size=2, n_steps=n_steps, seed=3, **SMALL)
    model.learn(4 * n_steps * 2)
    obs = env.reset()
    before, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "model")
    loaded = TGRPO.load(tmp_path / "model", env=env)
    after, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(before, after)
    assert loaded.group_size == 2 and loaded.n_steps == n_steps
    # standalone policy round trip
    model.policy.save(tmp_path / "policy.pth")
    policy_only = type(model.policy).load(tmp_path / "policy.pth")
    np.testing.assert_array_equal(policy_only.predict(obs, deterministic=True)[0], before)
    # continued training counts on from the saved step count
    steps = loaded.num_timesteps
    loaded.learn(4 * n_steps, reset_num_timesteps=False)
    assert loaded.num_timesteps >= steps + 4 * n_steps


def test_schedules_and_target_kl() -> None:
    class CountRounds(BaseCallback):
        rounds = 0

        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:
            self.rounds += 1

    env = make_vec_env("CartPole-v1", n_envs=4, seed=0)
    model = TGRPO(
        "MlpPolicy", env, group_size=2, n_steps=50, n_epochs=10, batch_size=None, target_kl=1e-9,
        learning_rate=lambda progress: 1e-3 * progress, clip_range=lambda progress: 0.1 + 0.1 * progress,
    )  # fmt: skip
    counter = CountRounds()
    model.learn(400, callback=counter)
    # the first epoch of a round has ratio 1 (KL 0); the second exceeds 1.5 * target_kl and stops the round
    assert model._n_updates == 2 * counter.rounds
    logged = model.logger.name_to_value  # the last round's train/ values (dumped at the next iteration)
    progress = model._current_progress_remaining
    assert logged["train/learning_rate"] == pytest.approx(1e-3 * progress)
    assert logged["train/clip_range"] == pytest.approx(0.1 + 0.1 * progress)


def test_same_seed_same_training() -> None:
    def run() -> list[np.ndarray]:
        model = TGRPO("MlpPolicy", make_vec_env("CartPole-v1", n_envs=4, seed=0), group_size=2, seed=11, **SMALL)
        model.learn(800)
        return [p.detach().clone().numpy() for p in model.policy.parameters()]

    for first, second in zip(run(), run(), strict=True):
        np.testing.assert_array_equal(first, second)


def test_buffer_is_exported_and_used() -> None:
    model = TGRPO("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2), group_size=2, **SMALL)
    assert isinstance(model.rollout_buffer, GroupRolloutBuffer)


# --- the armait case-study envs and the MAIT policy ---------------------------------------------------------------

ARMAIT_ENVS = {
    "armait/UavDataCollection-v0": dict(n_devices=6, n_uavs=2),
    "armait/UavMec-v0": dict(n_ues=6, n_uavs=2, n_slots=5),
}


@pytest.mark.parametrize("env_id", list(ARMAIT_ENVS))
def test_armait_envs_share_group_starts(env_id: str) -> None:
    env_kwargs = ARMAIT_ENVS[env_id]
    import armait_envs  # noqa: F401  (registers the armait/ ids)

    env = make_vec_env(env_id, n_envs=4, seed=0, env_kwargs=env_kwargs)
    model = TGRPO("MultiInputPolicy", env, group_size=2, n_steps=20, seed=0, **SMALL)
    _collect_round(model)
    nodes = model.rollout_buffer.observations["nodes"][0]
    np.testing.assert_array_equal(nodes[0], nodes[1])
    np.testing.assert_array_equal(nodes[2], nodes[3])
    assert not np.array_equal(nodes[0], nodes[2])
    model.learn(100)


@pytest.mark.parametrize("env_id", list(ARMAIT_ENVS))
def test_mait_policy_alias_is_critic_free(tmp_path, env_id: str) -> None:
    env_kwargs = ARMAIT_ENVS[env_id]
    import armait_envs  # noqa: F401

    env = make_vec_env(env_id, n_envs=4, seed=0, env_kwargs=env_kwargs)
    mait_kwargs = dict(
        d_model=16, n_heads=2, n_layers=2, attention_ratio=0.5, n_decoder_layers=1,
        encoder_kwargs=dict(mamba_headdim=16), static_node_features=env.get_attr("N_STATIC_NODE_FEATURES")[0],
    )  # fmt: skip
    model = TGRPO("MaitPolicy", env, group_size=2, n_steps=20, seed=0, n_epochs=1, policy_kwargs=mait_kwargs)
    assert model.policy.with_critic is False and model.policy.value_net is None
    assert not any(name.startswith("value_net") for name, _ in model.policy.named_parameters())
    model.learn(80)
    obs = env.reset()
    before, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "mait")
    np.testing.assert_array_equal(TGRPO.load(tmp_path / "mait", env=env).predict(obs, deterministic=True)[0], before)


MAIT_SMALL = dict(
    d_model=16, n_heads=2, n_layers=2, attention_ratio=0.5, n_decoder_layers=1, encoder_kwargs=dict(mamba_headdim=16)
)


@pytest.mark.parametrize("algo", ["A2C", "PPO", "SAC", "DDPG"])
def test_table_iii_baselines_run_with_the_mait_extractor(algo: str) -> None:
    """The paper's Table III baselines on the continuous case-study env, each with MAIT features (docs/tgrpo.md)."""
    import stable_baselines3

    import armait_envs  # noqa: F401
    from armait_policies import MaitExtractor, MaitPolicy

    env = gym.make("armait/UavMec-v0", n_ues=6, n_uavs=2, n_slots=5)
    mait = {**MAIT_SMALL, "static_node_features": env.unwrapped.N_STATIC_NODE_FEATURES}
    if algo in ("A2C", "PPO"):  # actor-critic: the whole MAIT policy, with its critic
        extra = dict(batch_size=8) if algo == "PPO" else {}
        model = getattr(stable_baselines3, algo)(MaitPolicy, env, n_steps=8, policy_kwargs=mait, seed=0, **extra)
    else:  # off-policy: SB3's actor and Q networks on top of the MAIT features extractor
        policy_kwargs = dict(features_extractor_class=MaitExtractor, features_extractor_kwargs=mait, net_arch=[32])
        model = getattr(stable_baselines3, algo)(
            "MultiInputPolicy",
            env,
            buffer_size=200,
            learning_starts=8,
            batch_size=8,
            policy_kwargs=policy_kwargs,
            seed=0,
        )
        assert isinstance(model.actor.features_extractor, MaitExtractor)
    model.learn(16)
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert env.action_space.contains(action.astype(env.action_space.dtype))
