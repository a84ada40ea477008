"""The pointer head's distance prior (DAR, Wang et al. 2024): ``u - alpha log d`` against references written here."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.utils import obs_as_tensor

from armait.planner import LearnedPlanner, make_policy
from armait.recipes import CPU_POLICY
from armait_envs.data_collection import UavDataCollectionEnv
from armait_policies.heads import MIN_DISTANCE, PointerHead
from armait_policies.policies import MaitPolicy

TINY_POLICY = {**CPU_POLICY, "d_model": 32, "n_heads": 4, "n_layers": 1}
ENV_KWARGS = {"n_devices": 8, "n_uavs": 2}


def test_head_subtracts_alpha_log_distance_after_clipping():
    gen = th.Generator().manual_seed(3)
    plain = PointerHead(8).double()
    biased = PointerHead(8, distance_bias=1.5).double()
    biased.load_state_dict(plain.state_dict())
    agents = th.randn(2, 1, 8, generator=gen, dtype=th.float64)
    stops = th.randn(2, 5, 8, generator=gen, dtype=th.float64)
    stop_mask = th.ones(2, 5, dtype=th.bool)
    distances = th.rand(2, 1, 5, generator=gen, dtype=th.float64) + 0.01
    distances[0, 0, 2] = 0.0  # a stop under the agent: floored, so finite
    u = plain(agents, stops, stop_mask).detach()
    reshaped = biased(agents, stops, stop_mask, distances=distances).detach()
    for b in range(2):
        for k in range(5):
            d = max(float(distances[b, 0, k]), MIN_DISTANCE)
            assert math.isclose(float(reshaped[b, 0, k]), float(u[b, 0, k]) - 1.5 * math.log(d), abs_tol=1e-9)
    # The softmax is the plain policy times the prior d^-alpha, renormalised (eq. 15 with the prior).
    probs = th.softmax(reshaped[1, 0], -1)
    prior = th.softmax(u[1, 0], -1) * distances[1, 0] ** -1.5
    th.testing.assert_close(probs, prior / prior.sum())


def test_head_refuses_a_bad_alpha_or_missing_distances():
    for bad in (-0.5, float("nan")):
        with pytest.raises(ValueError, match="distance_bias must be >= 0"):
            PointerHead(8, distance_bias=bad)
    head = PointerHead(8, distance_bias=1.0)
    agents, stops, mask = th.zeros(1, 1, 8), th.zeros(1, 3, 8), th.ones(1, 3, dtype=th.bool)
    with pytest.raises(ValueError, match=r"needs distances of shape \(1, 1, 3\), got None"):
        head(agents, stops, mask)
    with pytest.raises(ValueError, match=r"got \(1, 1, 2\)"):
        head(agents, stops, mask, distances=th.ones(1, 1, 2))


def test_policy_reshapes_its_logits_by_the_agent_to_stop_distances():
    env = UavDataCollectionEnv(construction="sequential", **ENV_KWARGS)
    plain = make_policy(ENV_KWARGS, TINY_POLICY)
    biased = make_policy(ENV_KWARGS, {**TINY_POLICY, "distance_bias": 2.0})
    biased.load_state_dict(plain.state_dict())
    obs, _ = env.reset(seed=4)
    for action in (3, 5):  # fly to two devices, so the UAV stands away from the depot
        obs, *_ = env.step(action)
    batch = obs_as_tensor({key: value[None] for key, value in obs.items()}, "cpu")
    with th.no_grad():
        u = plain.get_distribution(batch).logits[0, 0]
        reshaped = biased.get_distribution(batch).logits[0, 0]
    stops = np.vstack([obs["depot"][None], obs["nodes"][:, :2]])
    d = np.linalg.norm(stops - obs["uavs"][0, :2], axis=1)
    expected = u.double().numpy() - 2.0 * np.log(np.maximum(d, MIN_DISTANCE))
    np.testing.assert_allclose(reshaped.double().numpy(), expected, rtol=1e-5, atol=1e-4)
    assert biased._get_constructor_parameters()["distance_bias"] == 2.0


def test_only_the_pointer_head_takes_a_distance_prior():
    box = spaces.Box(-1.0, 1.0, (4, 5), dtype=np.float32)
    with pytest.raises(ValueError, match="distance_bias=1.0 needs the pointer head"):
        MaitPolicy(box, spaces.Discrete(3), lambda _: 0.0, d_model=16, n_heads=2, n_layers=1, distance_bias=1.0)


def test_a_checkpoint_keeps_its_prior_and_a_load_can_replace_it(tmp_path):
    policy_kwargs = {**TINY_POLICY, "distance_bias": 0.75}
    policy = make_policy(ENV_KWARGS, policy_kwargs)
    path = LearnedPlanner(policy, ENV_KWARGS, metadata={"policy_kwargs": policy_kwargs}).save(tmp_path / "p.pt")
    assert LearnedPlanner.load(path).policy.action_net.distance_bias == 0.75
    replaced = LearnedPlanner.load(path, distance_bias=3.0)
    assert replaced.policy.action_net.distance_bias == 3.0
    env = UavDataCollectionEnv(**ENV_KWARGS)
    instance = env.sample_instance(seed=2)
    assert replaced.evaluate(env, instance, seed=0)["invalid_actions"] == 0


def test_a_dominant_prior_decodes_nearest_neighbour():
    """With alpha far above the clipped logits (|u| <= C = 10), greedy decoding takes the nearest allowed stop."""
    env = UavDataCollectionEnv(construction="sequential", **ENV_KWARGS)
    policy = make_policy(ENV_KWARGS, {**TINY_POLICY, "distance_bias": 1e3})
    obs, _ = env.reset(seed=7)
    done, steps = False, 0
    while not done:
        action, _ = policy.predict(obs, deterministic=True)
        stops = np.vstack([obs["depot"][None], obs["nodes"][:, :2]])
        d = np.linalg.norm(stops - obs["uavs"][0, :2], axis=1)
        allowed = obs["action_mask"][0] > 0.5
        assert int(action) == int(np.flatnonzero(allowed)[np.argmin(d[allowed])])
        obs, _, terminated, truncated, _ = env.step(int(action))
        done, steps = terminated or truncated, steps + 1
    assert steps >= ENV_KWARGS["n_devices"]


def test_set_prior_copies_the_weights_and_records_alpha(tmp_path, capsys):
    from armait.checkpoints import shipped_path
    from armait.cli import main

    policy = make_policy(ENV_KWARGS, TINY_POLICY)
    source = LearnedPlanner(policy, ENV_KWARGS, metadata={"policy_kwargs": TINY_POLICY, "seed": 5}).save(
        tmp_path / "p.pt"
    )
    out = tmp_path / "prior.pt"
    assert main(["set-prior", str(source), "--distance-bias", "1.5", "--out", str(out)]) == 0
    copy = LearnedPlanner.load(out)
    assert copy.policy.action_net.distance_bias == 1.5
    assert copy.metadata["distance_bias"] == 1.5 and copy.metadata["distance_bias_of"] == "p.pt"
    assert copy.metadata["seed"] == 5
    for (key, a), b in zip(policy.state_dict().items(), copy.policy.state_dict().values(), strict=True):
        assert th.equal(a, b), key
    env = UavDataCollectionEnv(**ENV_KWARGS)
    instance = env.sample_instance(seed=3)
    with_prior = LearnedPlanner.load(source, distance_bias=1.5)
    assert copy.solve(instance, env) == with_prior.solve(instance, env)
    capsys.readouterr()
    out.write_bytes(b"kept")
    for argv, fragment in (
        (["--distance-bias", "-2"], "distance_bias must be a finite number >= 0, got -2.0"),
        (["--distance-bias", "inf"], "got inf"),
    ):
        assert main(["set-prior", str(source), *argv, "--out", str(out)]) == 2
        assert fragment in capsys.readouterr().err
    assert main(["set-prior", str(shipped_path("mec100")), "--distance-bias", "1", "--out", str(out)]) == 2
    assert "is not a Case 2 planner checkpoint with a pointer head" in capsys.readouterr().err
    assert main(["set-prior", str(source), "--distance-bias", "1", "--out", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err
    assert out.read_bytes() == b"kept"  # nothing written by a refused call
