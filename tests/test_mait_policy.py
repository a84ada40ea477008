"""MaitPolicy / MaitExtractor: masks, bounds, references, invariances, encoding modes, save/load, SB3 training."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import A2C, PPO
from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution

import armait_envs  # noqa: F401  (registers the armait/ envs)
from armait_envs.data_collection import UavDataCollectionEnv
from armait_policies import MaitExtractor, MaitPolicy

SMALL = dict(
    d_model=16, n_heads=2, n_layers=2, attention_ratio=0.5, n_decoder_layers=1, encoder_kwargs=dict(mamba_headdim=16)
)


def lr(_: float) -> float:
    return 3e-4


def discrete_space(max_nodes: int, n_uavs: int = 3, node_features: int = 4) -> tuple[spaces.Dict, spaces.Space]:
    obs_space = spaces.Dict(
        {
            "nodes": spaces.Box(0.0, 1.0, (max_nodes, node_features), np.float32),
            "node_mask": spaces.Box(0.0, 1.0, (max_nodes,), np.float32),
            "uavs": spaces.Box(0.0, 1.0, (n_uavs, 5), np.float32),
            "depot": spaces.Box(0.0, 1.0, (2,), np.float32),
            "step": spaces.Box(0.0, 50.0, (1,), np.float32),
            "action_mask": spaces.Box(0.0, 1.0, (n_uavs, max_nodes + 1), np.float32),
        }
    )
    return obs_space, spaces.MultiDiscrete([max_nodes + 1] * n_uavs)


def discrete_obs(n_real: int, max_nodes: int, n_uavs: int = 3, seed: int = 0, batch: int = 2) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    nodes = np.zeros((batch, max_nodes, 4), np.float32)
    nodes[:, :n_real] = rng.uniform(size=(batch, n_real, 4))
    nodes[:, :n_real, 3] = rng.integers(0, 2, size=(batch, n_real))
    node_mask = np.zeros((batch, max_nodes), np.float32)
    node_mask[:, :n_real] = 1.0
    action_mask = np.zeros((batch, n_uavs, max_nodes + 1), np.float32)
    action_mask[:, :, : n_real + 1] = rng.uniform(size=(batch, n_uavs, n_real + 1)) < 0.7
    action_mask[:, :, 0] = 1.0
    return {
        "nodes": nodes,
        "node_mask": node_mask,
        "uavs": rng.uniform(size=(batch, n_uavs, 5)).astype(np.float32),
        "depot": np.full((batch, 2), 0.5, np.float32),
        "step": rng.integers(0, 20, size=(batch, 1)).astype(np.float32),
        "action_mask": action_mask,
    }


def to_tensor(obs: dict[str, np.ndarray]) -> dict[str, th.Tensor]:
    return {key: th.as_tensor(value) for key, value in obs.items()}


def make_policy(obs_space, action_space, seed: int = 0, **kwargs) -> MaitPolicy:
    th.manual_seed(seed)
    return MaitPolicy(obs_space, action_space, lr, **{**SMALL, **kwargs})


def pointer_logits(policy: MaitPolicy, obs: dict[str, th.Tensor]) -> th.Tensor:
    with th.no_grad():
        dist = policy.get_distribution(obs)
        return th.log_softmax(dist.conditional_logits(dist.mode()), dim=-1)


class HighwayLike(gym.Env):
    """A highway-env-Kinematics-shaped env: (vehicles, [presence, x, y, vx, vy]), row 0 the ego vehicle."""

    def __init__(self, continuous: bool = False) -> None:
        self.observation_space = spaces.Box(-1.0, 1.0, (5, 5), np.float32)
        if continuous:
            self.action_space = spaces.Box(np.array([-5.0, -0.5], np.float32), np.array([5.0, 0.5], np.float32))
        else:
            self.action_space = spaces.Discrete(3)
        self._t = 0

    def _obs(self) -> np.ndarray:
        obs = self.np_random.uniform(-1.0, 1.0, (5, 5)).astype(np.float32)
        present = self.np_random.integers(1, 5)
        obs[:, 0] = 0.0
        obs[: present + 1, 0] = 1.0
        obs[present + 1 :, 1:] = 0.0
        return obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return self._obs(), {}

    def step(self, action):
        self._t += 1
        reward = float(np.asarray(action).reshape(-1)[0] == 1) if self.action_space.shape == () else 0.0
        return self._obs(), reward, False, self._t >= 20, {}


# ---------------------------------------------------------------------------------------------------- masks, bounds
def test_predict_respects_the_action_mask_without_extra_arguments():
    obs_space, action_space = discrete_space(max_nodes=10)
    policy = make_policy(obs_space, action_space)
    obs = discrete_obs(n_real=7, max_nodes=10, batch=32, seed=1)
    for deterministic in (False, True):
        actions, _ = policy.predict(obs, deterministic=deterministic)
        allowed = np.take_along_axis(obs["action_mask"], actions[..., None], axis=-1)[..., 0]
        assert allowed.all()
        for row in actions:
            nodes = [stop for stop in row if stop != 0]
            assert len(nodes) == len(set(nodes))


def test_discrete_env_episode_has_no_invalid_actions_or_conflicts():
    env = UavDataCollectionEnv(n_devices=15, n_uavs=3)
    policy = make_policy(env.observation_space, env.action_space, static_node_features=3)
    obs, _ = env.reset(seed=0)
    done, info = False, {}
    while not done:
        action, _ = policy.predict(obs, deterministic=False)
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    assert info["invalid_actions"] == 0 and info["conflicts"] == 0


def continuous_space(max_nodes: int = 8, n_uavs: int = 2) -> tuple[spaces.Dict, spaces.Box]:
    obs_space = spaces.Dict(
        {
            "nodes": spaces.Box(0.0, 1.0, (max_nodes, 5), np.float32),
            "node_mask": spaces.Box(0.0, 1.0, (max_nodes,), np.float32),
            "uavs": spaces.Box(0.0, 1.0, (n_uavs, 3), np.float32),
            "step": spaces.Box(0.0, 60.0, (1,), np.float32),
        }
    )
    low = np.tile(np.array([-math.pi, 0.0], np.float32), (n_uavs, 1))
    high = np.tile(np.array([math.pi, 30.0], np.float32), (n_uavs, 1))
    return obs_space, spaces.Box(low, high, dtype=np.float32)


def continuous_obs(batch: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "nodes": rng.uniform(size=(batch, 8, 5)).astype(np.float32),
        "node_mask": (np.arange(8) < 6).astype(np.float32)[None].repeat(batch, 0),
        "uavs": rng.uniform(size=(batch, 2, 3)).astype(np.float32),
        "step": rng.integers(0, 60, size=(batch, 1)).astype(np.float32),
    }


def test_continuous_actions_stay_in_bounds_and_log_prob_matches_tanh_gaussian():
    obs_space, action_space = continuous_space()
    policy = make_policy(obs_space, action_space, log_std_init=1.5)  # wide, so many samples saturate the tanh
    obs = continuous_obs(batch=256)
    actions, _ = policy.predict(obs, deterministic=False)
    assert actions.shape == (256, 2, 2)
    assert np.all(actions >= action_space.low) and np.all(actions <= action_space.high)
    deterministic, _ = policy.predict(obs, deterministic=True)
    assert np.all(deterministic >= action_space.low) and np.all(deterministic <= action_space.high)

    obs_t = to_tensor(obs)
    with th.no_grad():
        squashed, values, log_prob = policy(obs_t)
        dist = policy.get_distribution(obs_t)
    assert isinstance(dist, SquashedDiagGaussianDistribution)
    assert squashed.abs().max() <= 1.0 and values.shape == (256, 1)
    mean, std = dist.distribution.mean.double(), dist.distribution.stddev.double()
    ref = th.distributions.TransformedDistribution(
        th.distributions.Normal(mean, std), [th.distributions.TanhTransform(cache_size=1)]
    )
    flat = squashed.reshape(256, -1).double().clamp(-1 + 1e-6, 1 - 1e-6)
    keep = flat.abs().max(dim=1).values < 0.999  # atanh is ill-conditioned at the edge in float32
    with th.no_grad():
        evaluated = policy.evaluate_actions(obs_t, squashed)[1].double()
    th.testing.assert_close(evaluated[keep], ref.log_prob(flat).sum(-1)[keep], rtol=1e-3, atol=1e-3)
    # Eq. 16: the deterministic action is tanh(W h), mapped onto [low, high] by SB3's unscale_action.
    expected = policy.unscale_action(th.tanh(dist.distribution.mean).numpy().reshape(256, 2, 2))
    th.testing.assert_close(th.as_tensor(deterministic), th.as_tensor(expected))


def test_gaussian_actions_are_stored_after_sampling():
    obs_space, action_space = continuous_space()
    policy = make_policy(obs_space, action_space)
    with th.no_grad():
        dist = policy.get_distribution(to_tensor(continuous_obs(batch=4)))
        actions = dist.sample()
    th.testing.assert_close(th.tanh(dist.gaussian_actions), actions)
    th.testing.assert_close(dist.log_prob(actions, dist.gaussian_actions), dist.log_prob(actions), atol=1e-3, rtol=0)


# ---------------------------------------------------------------------------------------------------- invariances
@pytest.mark.parametrize("encoding", ["cached", "uncached", "per_step"])
def test_padding_invariance(encoding):
    small_space, small_actions = discrete_space(max_nodes=8)
    big_space, big_actions = discrete_space(max_nodes=13)
    small = make_policy(small_space, small_actions, encoding=encoding)
    big = make_policy(big_space, big_actions, seed=1, encoding=encoding)
    big.load_state_dict(small.state_dict())
    obs = discrete_obs(n_real=6, max_nodes=8, batch=3)
    padded = {key: value.copy() for key, value in obs.items()}
    padded["nodes"] = np.pad(obs["nodes"], ((0, 0), (0, 5), (0, 0)))
    padded["node_mask"] = np.pad(obs["node_mask"], ((0, 0), (0, 5)))
    padded["action_mask"] = np.pad(obs["action_mask"], ((0, 0), (0, 0), (0, 5)))
    small_obs, big_obs = to_tensor(obs), to_tensor(padded)
    th.testing.assert_close(pointer_logits(big, big_obs)[..., :9], pointer_logits(small, small_obs), atol=1e-4, rtol=0)
    assert th.all(pointer_logits(big, big_obs)[..., 9:] < -1e6)
    with th.no_grad():
        th.testing.assert_close(big.predict_values(big_obs), small.predict_values(small_obs), atol=1e-4, rtol=0)


@pytest.mark.parametrize("encoding", ["cached", "per_step"])
def test_row_order_invariance_with_hilbert_order(encoding):
    obs_space, action_space = discrete_space(max_nodes=9)
    policy = make_policy(obs_space, action_space, encoding=encoding, order="hilbert")
    obs = discrete_obs(n_real=9, max_nodes=9, batch=2, seed=3)
    perm = np.random.default_rng(0).permutation(9)
    permuted = {key: value.copy() for key, value in obs.items()}
    permuted["nodes"] = obs["nodes"][:, perm]
    permuted["action_mask"] = np.concatenate([obs["action_mask"][..., :1], obs["action_mask"][..., 1:][..., perm]], -1)
    obs_t, perm_t = to_tensor(obs), to_tensor(permuted)
    with th.no_grad():
        dist = policy.get_distribution(obs_t)
        actions = dist.sample()
        log_prob = dist.log_prob(actions)
        entropy = dist.entropy()
        # Stop i + 1 of the original observation is stop inverse[i] + 1 of the permuted one.
        inverse = th.as_tensor(np.argsort(perm))
        mapped = th.where(actions > 0, inverse[(actions - 1).clamp_min(0)] + 1, actions)
        dist_perm = policy.get_distribution(perm_t)
        th.testing.assert_close(dist_perm.log_prob(mapped), log_prob, atol=1e-4, rtol=0)
        th.testing.assert_close(dist_perm.entropy(), entropy, atol=1e-4, rtol=0)
        th.testing.assert_close(policy.predict_values(perm_t), policy.predict_values(obs_t), atol=1e-4, rtol=0)


def test_per_step_and_cached_give_the_same_distribution():
    obs_space, action_space = discrete_space(max_nodes=10)
    uncached = make_policy(obs_space, action_space, encoding="uncached", static_node_features=3)
    cached = make_policy(obs_space, action_space, seed=1, encoding="cached", static_node_features=3)
    cached.load_state_dict(uncached.state_dict())
    obs = discrete_obs(n_real=8, max_nodes=10, batch=3, seed=4)
    # Rows 0 and 2 share the instance (static features) but not the state, so the batch holds two instances.
    for key in ("nodes", "node_mask", "depot"):
        obs[key][2] = obs[key][0]
    obs["nodes"][2, :, 3] = 1.0 - obs["nodes"][0, :, 3]
    obs_t = to_tensor(obs)
    reference = pointer_logits(uncached, obs_t)
    for _ in range(2):  # the second call is served from the cache
        th.testing.assert_close(pointer_logits(cached, obs_t), reference, atol=1e-5, rtol=0)
    assert len(cached.features_extractor._cache) == 2
    # With gradients on (training), duplicates are still encoded once, and the result is the same.
    values_ps, log_prob_ps, entropy_ps = uncached.evaluate_actions(obs_t, th.zeros(3, 3))
    values_c, log_prob_c, entropy_c = cached.evaluate_actions(obs_t, th.zeros(3, 3))
    th.testing.assert_close(log_prob_c, log_prob_ps, atol=1e-5, rtol=0)
    th.testing.assert_close(entropy_c, entropy_ps, atol=1e-5, rtol=0)
    th.testing.assert_close(values_c, values_ps, atol=1e-5, rtol=0)
    # An optimizer step changes the weights in place: the cache must not serve stale encodings.
    (-log_prob_c.mean()).backward()
    cached.optimizer.step()
    uncached.load_state_dict(cached.state_dict())
    th.testing.assert_close(pointer_logits(cached, obs_t), pointer_logits(uncached, obs_t), atol=1e-5, rtol=0)
    # Replacing the parameter objects (assign=True) is detected as well.
    fresh = make_policy(obs_space, action_space, seed=7, encoding="uncached", static_node_features=3)
    cached.load_state_dict(fresh.state_dict(), assign=True)
    th.testing.assert_close(pointer_logits(cached, obs_t), pointer_logits(fresh, obs_t), atol=1e-5, rtol=0)


# ---------------------------------------------------------------------------------------------------- critic, I/O
def test_without_critic_there_are_no_value_parameters_and_values_are_zero():
    obs_space, action_space = discrete_space(max_nodes=6)
    policy = make_policy(obs_space, action_space, with_critic=False)
    assert policy.value_net is None
    assert not any(name.startswith("value_net") for name, _ in policy.named_parameters())
    with_critic = make_policy(obs_space, action_space)
    n_value = sum(p.numel() for p in with_critic.value_net.parameters())
    assert sum(p.numel() for p in with_critic.parameters()) - sum(p.numel() for p in policy.parameters()) == n_value
    obs_t = to_tensor(discrete_obs(n_real=6, max_nodes=6, batch=4))
    actions, values, _ = policy(obs_t)
    assert th.equal(values, th.zeros(4, 1))
    assert th.equal(policy.evaluate_actions(obs_t, actions)[0], th.zeros(4, 1))
    assert th.equal(policy.predict_values(obs_t), th.zeros(4, 1))


def test_policy_save_load_gives_identical_deterministic_actions(tmp_path):
    obs_space, action_space = discrete_space(max_nodes=7)
    policy = make_policy(
        obs_space, action_space, encoding="uncached", encoder="transformer", encoder_kwargs=None, with_critic=False
    )
    path = tmp_path / "policy.pt"
    policy.save(path)
    loaded = MaitPolicy.load(path)
    assert loaded._get_constructor_parameters().keys() == policy._get_constructor_parameters().keys()
    obs = discrete_obs(n_real=5, max_nodes=7, batch=8)
    np.testing.assert_array_equal(
        loaded.predict(obs, deterministic=True)[0], policy.predict(obs, deterministic=True)[0]
    )
    assert loaded.features_extractor.encoding == "uncached" and loaded.value_net is None
    assert loaded._get_constructor_parameters()["features_extractor_kwargs"]["encoder"] == "transformer"


def test_the_flat_and_the_nested_extractor_arguments_build_the_same_policy():
    """SB3's ``features_extractor_kwargs`` and the flat form (architectures.yml, recipes, saved checkpoints) are one
    policy; a flat argument overrides a nested one, so a policy can be rebuilt from its constructor parameters with
    one of them changed."""
    obs_space, action_space = discrete_space(max_nodes=6)
    flat = make_policy(obs_space, action_space, extractor_kwargs={"locate_agents": True})
    th.manual_seed(0)
    nested = MaitPolicy(obs_space, action_space, lr, features_extractor_kwargs={**SMALL, "locate_agents": True})
    assert flat.features_extractor_kwargs == nested.features_extractor_kwargs
    assert flat.features_extractor.locate_agents and flat.features_extractor.encoding == "cached"
    obs = discrete_obs(n_real=5, max_nodes=6)
    np.testing.assert_array_equal(flat.predict(obs, deterministic=True)[0], nested.predict(obs, deterministic=True)[0])
    rebuilt = MaitPolicy(**{**nested._get_constructor_parameters(), "max_steps": 80})
    assert rebuilt.features_extractor.embedding.temporal.weight.shape[0] == 80
    assert "d_model" not in nested._get_constructor_parameters()  # the extractor's arguments are declared once


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"depth": 3}, r"MaitPolicy: \['depth'\] are not MaitExtractor arguments"),
        ({"features_extractor_kwargs": {"width": 8}}, r"features_extractor_kwargs: \['width'\] are not MaitExtractor"),
        ({"extractor_kwargs": {"cache": 3}}, r"extractor_kwargs: \['cache'\] are not MaitExtractor arguments"),
        ({"extractor_kwargs": {"n_layers": 3}}, r"\['n_layers'\] given both flat and in extractor_kwargs"),
        ({"encoder": "gnn"}, r"\['mamba_headdim'\] do not apply to encoder 'gnn'"),
    ],
)
def test_an_argument_the_extractor_does_not_take_is_refused_by_name(kwargs, message):
    obs_space, action_space = discrete_space(max_nodes=5)
    with pytest.raises(ValueError, match=message):
        make_policy(obs_space, action_space, **kwargs)


def test_bad_arguments_raise_value_errors():
    obs_space, action_space = discrete_space(max_nodes=5)
    with pytest.raises(ValueError, match="use_sde"):
        MaitPolicy(obs_space, action_space, lr, use_sde=True, **SMALL)
    with pytest.raises(ValueError, match="encoding"):
        make_policy(obs_space, action_space, encoding="sometimes")
    with pytest.raises(ValueError, match="action_space"):
        make_policy(obs_space, spaces.MultiDiscrete([4] * 3))
    with pytest.raises(ValueError, match="action_space"):
        make_policy(obs_space, spaces.MultiBinary(3))
    with pytest.raises(ValueError, match="missing"):
        MaitExtractor(spaces.Dict({"nodes": obs_space["nodes"]}))
    with pytest.raises(ValueError, match="static_node_features"):
        make_policy(obs_space, action_space, static_node_features=9)
    with pytest.raises(ValueError, match="Box"):
        MaitExtractor(spaces.Box(0.0, 1.0, (4,)))


# ---------------------------------------------------------------------------------------------------- SB3 training
def test_ppo_learns_on_the_discrete_env_and_round_trips(tmp_path):
    env = gym.make("armait/UavDataCollection-v0", n_devices=6, n_uavs=2)
    kwargs = {**SMALL, "static_node_features": UavDataCollectionEnv.N_STATIC_NODE_FEATURES}
    model = PPO(MaitPolicy, env, n_steps=64, batch_size=32, n_epochs=2, policy_kwargs=kwargs, seed=0)
    model.learn(192)
    obs, _ = env.reset(seed=3)
    path = tmp_path / "ppo_mait"
    model.save(path)
    loaded = PPO.load(path, env=env)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def test_a2c_runs_on_the_continuous_env():
    env = gym.make("armait/UavMec-v0", n_ues=6, n_uavs=2, n_slots=8)
    model = A2C(MaitPolicy, env, n_steps=8, policy_kwargs={**SMALL, "static_node_features": 2}, seed=0)
    model.learn(64)
    actions, _ = model.predict(env.reset(seed=1)[0], deterministic=False)
    assert np.all(actions >= env.action_space.low) and np.all(actions <= env.action_space.high)


@pytest.mark.parametrize("continuous", [False, True])
def test_ppo_runs_on_a_highway_like_box_observation(continuous):
    env = HighwayLike(continuous=continuous)
    model = PPO(MaitPolicy, env, n_steps=32, batch_size=16, n_epochs=1, policy_kwargs=SMALL, seed=0)
    assert model.policy.features_extractor.encoding == "per_step"
    model.learn(64)
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action.astype(env.action_space.dtype))


def test_box_observation_padding_uses_the_presence_column():
    env = HighwayLike()
    policy = make_policy(env.observation_space, env.action_space)
    obs, _ = env.reset(seed=2)
    obs[4] = 0.0  # an absent vehicle row
    changed = obs.copy()
    changed[4, 1:] = 0.7  # features of an absent vehicle must not matter
    with th.no_grad():
        probs = policy.get_distribution(th.as_tensor(obs[None])).distribution.probs
        probs_changed = policy.get_distribution(th.as_tensor(changed[None])).distribution.probs
    th.testing.assert_close(probs, probs_changed, atol=1e-5, rtol=0)


@pytest.mark.slow
def test_ppo_improves_on_the_highway_like_env():
    env = HighwayLike()
    model = PPO(
        MaitPolicy, env, n_steps=256, batch_size=64, n_epochs=4, learning_rate=1e-3, policy_kwargs=SMALL, seed=0
    )
    model.learn(4096)
    obs, _ = env.reset(seed=0)
    chosen = [int(model.predict(env.reset(seed=s)[0], deterministic=True)[0]) for s in range(20)]
    assert np.mean(np.array(chosen) == 1) > 0.9, obs


def test_runs_on_highway_env_kinematics():
    highway_env = pytest.importorskip("highway_env")
    gym.register_envs(highway_env)
    env = gym.make("highway-fast-v0")
    policy = make_policy(env.observation_space, env.action_space)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        action, _ = policy.predict(obs, deterministic=True)
        assert env.action_space.contains(int(action))
        obs, *_ = env.step(action)


def test_agents_features_keep_each_uav_token_where_pooled_features_average_them():
    """``features="agents"``: [mean of stops ; agent 1 ; ... ; agent M], so an MLP actor can tell the UAVs apart."""
    env = gym.make("armait/UavMec-v0", n_ues=6, n_uavs=3, n_slots=4)
    obs, _ = env.reset(seed=0)
    batch = {key: th.as_tensor(value).unsqueeze(0) for key, value in obs.items()}
    th.manual_seed(0)
    pooled = MaitExtractor(env.observation_space, d_model=16, n_heads=2, n_layers=1)
    th.manual_seed(0)
    agents = MaitExtractor(env.observation_space, d_model=16, n_heads=2, n_layers=1, features="agents")
    assert (pooled.features_dim, agents.features_dim) == (32, 64)
    with th.no_grad():
        mean, flat = pooled(batch), agents(batch)
    assert flat.shape == (1, 64)
    th.testing.assert_close(flat[:, :16], mean[:, :16])  # the same stops' mean
    th.testing.assert_close(flat[:, 16:].view(1, 3, 16).mean(dim=1), mean[:, 16:])  # whose mean is the pooled half
    with pytest.raises(ValueError, match="features must be one of"):
        MaitExtractor(env.observation_space, d_model=16, n_heads=2, n_layers=1, features="tokens")
