"""The sequential construction stack: AM-style per-instance decoding, POMO starts in T-GRPO, search, checkpoints."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from armait.planner import LearnedPlanner, build_plans, candidates, make_policy
from armait.recipes import CPU_POLICY
from armait_envs.batched import DataCollectionVecEnv
from armait_envs.data_collection import UavDataCollectionEnv, dihedral
from armait_policies.extractor import DecoderLayer
from armait_policies.grouped import InstanceGroups, InstanceMemo
from armait_policies.heads import PointerHead
from sb3_tgrpo import TGRPO

TINY_POLICY = {**CPU_POLICY, "d_model": 32, "n_heads": 4, "n_layers": 1}
ENV_KWARGS = {"n_devices": 8, "n_uavs": 2}


def grouped_batch(seed: int = 0):
    gen = th.Generator().manual_seed(seed)
    stops = th.randn(3, 6, 16, generator=gen)  # 3 instances
    index = th.tensor([2, 0, 0, 1, 2, 2, 1])
    agents = th.randn(len(index), 2, 16, generator=gen)
    stop_mask = th.ones(3, 6, dtype=th.bool)
    stop_mask[1, 4:] = False
    return stops, index, agents, stop_mask


def test_grouped_decoder_layer_equals_the_per_row_layer():
    th.manual_seed(0)
    layer = DecoderLayer(16, 4)
    stops, index, agents, stop_mask = grouped_batch()
    groups = InstanceGroups(index, 3)
    per_row = layer(agents, stops[index], stop_mask[index])
    key_mask = stop_mask[index].unsqueeze(1).expand(-1, 2, -1)
    th.testing.assert_close(layer.forward_grouped(agents, stops, groups, key_mask), per_row, rtol=1e-5, atol=1e-6)


def test_grouped_pointer_head_equals_the_per_row_head():
    th.manual_seed(1)
    head = PointerHead(16)
    stops, index, agents, stop_mask = grouped_batch(1)
    per_row = head(agents, stops[index], stop_mask[index])
    grouped = head(agents, stops, stop_mask, InstanceGroups(index, 3))
    th.testing.assert_close(grouped, per_row, rtol=1e-5, atol=1e-5)


def test_one_row_per_instance_takes_the_batched_path_and_equals_the_per_row_layer_and_head():
    th.manual_seed(3)
    layer, head = DecoderLayer(16, 4), PointerHead(16)
    stops, _, _, stop_mask = grouped_batch(3)
    agents = th.randn(3, 1, 16, generator=th.Generator().manual_seed(4))
    index = th.arange(3)
    groups = InstanceGroups(index, 3)
    assert groups.one_per_row and not InstanceGroups(th.tensor([1, 0, 2]), 3).one_per_row
    key_mask = stop_mask.unsqueeze(1)
    th.testing.assert_close(layer.forward_grouped(agents, stops, groups, key_mask), layer(agents, stops, stop_mask))
    th.testing.assert_close(
        head(agents, stops, stop_mask, groups), head(agents, stops, stop_mask), rtol=1e-5, atol=1e-5
    )


def test_rows_in_equal_instance_blocks_take_one_batched_product_and_equal_the_per_row_layer_and_head():
    th.manual_seed(5)
    layer, head = DecoderLayer(16, 4), PointerHead(16)
    stops, _, _, stop_mask = grouped_batch(5)
    index = th.tensor([0, 0, 1, 1, 2, 2])
    agents = th.randn(len(index), 2, 16, generator=th.Generator().manual_seed(6))
    groups = InstanceGroups(index, 3)
    assert groups.equal_blocks and not InstanceGroups(th.tensor([0, 0, 1, 2, 2, 2]), 3).equal_blocks
    assert not InstanceGroups(th.tensor([0, 1, 0, 1]), 2).equal_blocks
    key_mask = stop_mask[index].unsqueeze(1).expand(-1, 2, -1)
    per_row = layer(agents, stops[index], stop_mask[index])
    th.testing.assert_close(layer.forward_grouped(agents, stops, groups, key_mask), per_row, rtol=1e-5, atol=1e-6)
    th.testing.assert_close(
        head(agents, stops, stop_mask, groups), head(agents, stops[index], stop_mask[index]), rtol=1e-5, atol=1e-5
    )


def test_instance_memo_serves_a_repeated_batch_without_recomputing_and_drops_it_after_a_weight_change():
    layer = DecoderLayer(16, 4)
    memo = InstanceMemo(capacity=1)  # smaller than the batch: the repeated batch is still served whole
    stops = th.randn(3, 6, 16)
    calls = []

    def compute(tokens):
        calls.append(len(tokens))
        return layer.key_value(tokens)

    keys = [b"a", b"b", b"c"]
    first = memo.get(layer, keys, compute, stops)
    assert memo.get(layer, keys, compute, stops) is first and calls == [3]
    with th.no_grad():
        layer.key_value.weight.add_(1.0)
    th.testing.assert_close(memo.get(layer, keys, compute, stops), layer.key_value(stops))
    assert calls == [3, 3]


def test_grouped_gradients_equal_the_per_row_gradients():
    th.manual_seed(2)
    layer = DecoderLayer(16, 4)
    stops, index, agents, stop_mask = grouped_batch(2)
    key_mask = stop_mask[index].unsqueeze(1).expand(-1, 2, -1)
    grads = []
    for grouped in (True, False):
        layer.zero_grad()
        s = stops.clone().requires_grad_(True)
        out = (
            layer.forward_grouped(agents, s, InstanceGroups(index, 3), key_mask)
            if grouped
            else layer(agents, s[index], stop_mask[index])
        )
        out.square().sum().backward()
        grads.append(s.grad.clone())
    th.testing.assert_close(grads[0], grads[1], rtol=1e-4, atol=1e-5)


def test_tgrpo_distinct_first_actions_are_distinct_allowed_and_not_trained():
    env = DataCollectionVecEnv(8, **ENV_KWARGS)
    model = TGRPO(
        "MaitPolicy",
        env,
        group_size=4,
        n_steps=12,
        batch_size=None,
        n_epochs=1,
        distinct_first_actions=True,
        policy_kwargs=TINY_POLICY,
        seed=0,
    )
    _, callback = model._setup_learn(10_000, None)
    assert model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)
    buffer = model.rollout_buffer
    first = buffer.actions[0, :, 0].astype(int)
    masks = buffer.observations["action_mask"][0, :, 0] > 0.5
    for group in first.reshape(2, 4):
        assert len(set(group.tolist())) == 4
    assert masks[np.arange(8), first].all() and (first > 0).all()
    assert buffer.valid[0].all() and not buffer.trainable[0].any()
    assert buffer.trainable[1:].sum() == buffer.valid[1:].sum() == buffer.n_trainable
    model.train()  # one update on the trainable steps runs


def test_distinct_first_actions_needs_a_masked_discrete_space():
    with pytest.raises(ValueError, match="distinct_first_actions=True needs"):
        TGRPO("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2), group_size=2, n_steps=8, distinct_first_actions=True)


@pytest.mark.parametrize("k", range(8))
def test_dihedral_symmetries_keep_distances_and_energy(k):
    env = UavDataCollectionEnv(**ENV_KWARGS, construction="parallel")
    instance = env.sample_instance(seed=k)
    mapped = dict(instance)
    mapped["devices_xy"] = dihedral(instance["devices_xy"], env.area_m, k)
    mapped["depot_xy"] = dihedral(instance["depot_xy"], env.area_m, k)
    xy, xy_mapped = (
        np.vstack([instance["depot_xy"], instance["devices_xy"]]),
        np.vstack([mapped["depot_xy"], mapped["devices_xy"]]),
    )
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    np.testing.assert_allclose(np.linalg.norm(xy_mapped[:, None] - xy_mapped[None], axis=2), d, atol=1e-9)
    routes = [[0, 3, 5], [1, 2, 4, 6, 7]]
    assert env.replay_routes(routes, instance=mapped)["energy_j"] == pytest.approx(
        env.replay_routes(routes, instance=instance)["energy_j"], rel=1e-12
    )
    assert len({tuple(map(tuple, dihedral(xy, 1000.0, j))) for j in range(8)}) == 8


def test_search_candidates_and_best_plan_is_returned():
    assert len(candidates("augment", 1, 1, np.arange(5))) == 8
    assert len(candidates("augment-sample", 3, 2, np.arange(5))) == 8 * 2 * 4
    plan = candidates("sample", 5, 1, np.arange(5))
    assert [c.deterministic for c in plan] == [True] + [False] * 5
    policy = make_policy(ENV_KWARGS, TINY_POLICY)
    env = UavDataCollectionEnv(**ENV_KWARGS)
    instance = env.sample_instance(seed=3)
    results = build_plans(policy, env.config, [instance], plan, seed=0)
    for cost, routes in results:
        info = env.replay_routes(routes, instance=instance)
        assert cost == pytest.approx(info["energy_j"] + info["penalty_j"], rel=1e-9)
        assert info["invalid_actions"] == 0
    planner = LearnedPlanner(policy, ENV_KWARGS, search="sample", n_samples=5)
    best = planner.evaluate(env, instance, seed=0)
    assert best["energy_j"] + best["penalty_j"] == pytest.approx(min(cost for cost, _ in results), rel=1e-9)
    assert best["solve_time_s"] > 0


def test_forced_starts_begin_at_the_nearest_devices():
    policy = make_policy(ENV_KWARGS, TINY_POLICY)
    env = UavDataCollectionEnv(**ENV_KWARGS)
    instance = env.sample_instance(seed=5)
    order = np.argsort(np.linalg.norm(instance["devices_xy"] - instance["depot_xy"], axis=1))
    results = build_plans(policy, env.config, [instance], candidates("greedy", 1, 3, order), seed=0)
    assert [routes[0][0] for _, routes in results] == order[:3].tolist()


def test_checkpoint_round_trip_is_weights_only(tmp_path):
    policy = make_policy(ENV_KWARGS, TINY_POLICY)
    planner = LearnedPlanner(policy, ENV_KWARGS, metadata={"policy_kwargs": TINY_POLICY, "seed": 3})
    path = planner.save(tmp_path / "p.pt")
    loaded = LearnedPlanner.load(path, "greedy")
    for (key, a), b in zip(policy.state_dict().items(), loaded.policy.state_dict().values(), strict=True):
        th.testing.assert_close(a, b, msg=key)
    env = UavDataCollectionEnv(**ENV_KWARGS)
    instance = env.sample_instance(seed=1)
    assert planner.solve(instance, env) == loaded.solve(instance, env)
    assert loaded.metadata["seed"] == 3
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="is not a planner checkpoint"):
        LearnedPlanner.load(tmp_path / "junk.pt")
    with pytest.raises(ValueError, match="does not exist"):
        LearnedPlanner.load(tmp_path / "missing.pt")


def test_planner_decomposes_an_instance_above_its_token_slots():
    planner = LearnedPlanner(make_policy(ENV_KWARGS, TINY_POLICY), ENV_KWARGS)
    env = UavDataCollectionEnv(n_devices=12, n_uavs=2)
    instance = env.sample_instance(seed=0)
    parts = planner.decomposition(instance, env).parts  # ceil(12 / 8) sweep sectors of equal data
    assert len(parts) == 2 and sorted(np.concatenate(parts).tolist()) == list(range(12))
    info = planner.evaluate(env, instance)
    assert info["invalid_actions"] == 0 and sum(1 for route in info["routes"] if route) <= 2


def test_initial_weights_carry_over_to_another_size(tmp_path):
    from armait.training import initial_weights

    small = make_policy(ENV_KWARGS, TINY_POLICY)
    path = LearnedPlanner(small, ENV_KWARGS, metadata={"policy_kwargs": TINY_POLICY}).save(tmp_path / "s.pt")
    large = make_policy({"n_devices": 20, "n_uavs": 2}, TINY_POLICY)
    initial_weights(large, path)
    key = "features_extractor.embedding.temporal.weight"
    source, target = small.state_dict()[key], large.state_dict()[key]
    assert len(target) > len(source)
    th.testing.assert_close(target[: len(source)], source)
    th.testing.assert_close(target[len(source) :], source[-1:].expand(len(target) - len(source), -1))
    th.testing.assert_close(large.state_dict()["action_net.key.weight"], small.state_dict()["action_net.key.weight"])


def test_a_policy_grown_deeper_starts_with_the_checkpoints_plans_and_its_new_layers_learn(tmp_path):
    from armait.training import initial_weights

    env = UavDataCollectionEnv(**ENV_KWARGS)
    instance = env.sample_instance(seed=3)
    shallow = make_policy(ENV_KWARGS, TINY_POLICY)
    path = LearnedPlanner(shallow, ENV_KWARGS, metadata={"policy_kwargs": TINY_POLICY}).save(tmp_path / "s.pt")
    deep = make_policy(ENV_KWARGS, {**TINY_POLICY, "n_layers": 3})
    initial_weights(deep, path)
    plan = candidates("sample", 6, 4, np.arange(ENV_KWARGS["n_devices"]))
    config = {**env.config, "max_devices": ENV_KWARGS["n_devices"]}
    assert build_plans(deep, config, [instance], plan, seed=5) == build_plans(shallow, config, [instance], plan, seed=5)
    new = deep.features_extractor.encoder.layers[2]
    assert th.count_nonzero(new.mixer.out.weight) == 0 and th.count_nonzero(new.mlp.net[-1].weight) == 0
    envs = make_vec_env(lambda: UavDataCollectionEnv(**ENV_KWARGS), n_envs=2, seed=0)
    obs = {key: th.as_tensor(value) for key, value in envs.reset().items()}
    _, log_prob, _ = deep.evaluate_actions(obs, th.tensor([1, 2]))
    log_prob.sum().backward()
    assert th.count_nonzero(new.mixer.out.weight.grad) > 0 and th.count_nonzero(new.mlp.net[-1].weight.grad) > 0
    # the other way round (a checkpoint deeper than the policy) is refused, naming a layer the policy lacks
    LearnedPlanner(deep, ENV_KWARGS, metadata={"policy_kwargs": {**TINY_POLICY, "n_layers": 3}}).save(tmp_path / "d.pt")
    with pytest.raises(ValueError, match=r"weight 'features_extractor\.encoder\.layers\.1\..*' is in the checkpoint"):
        initial_weights(make_policy(ENV_KWARGS, TINY_POLICY), tmp_path / "d.pt")


def _rollout_logits(policy, envs, steps: int, memo: bool) -> list[th.Tensor]:
    """Greedy logits of a few lock-step rollouts: without grad (the inference path the memo serves), or with grad,
    which bypasses every cache (the reference)."""
    from stable_baselines3.common.utils import obs_as_tensor

    observations, out = envs.reset(), []
    for _ in range(steps):
        with th.no_grad() if memo else th.enable_grad():
            distribution = policy.get_distribution(obs_as_tensor(observations, policy.device))
            logits = distribution.conditional_logits(th.zeros(envs.num_envs, 1, dtype=th.long))[:, 0].detach()
        out.append(logits)
        observations, *_ = envs.step(logits.argmax(dim=-1).numpy())
    return out


@pytest.mark.parametrize("n_envs", [1, 4])  # one instance (a view of the memo) and several (stacked)
def test_inference_memo_serves_the_same_logits_and_follows_weight_changes(n_envs):
    policy = make_policy(ENV_KWARGS, TINY_POLICY)
    extractor = policy.features_extractor
    envs = DataCollectionVecEnv(n_envs, **ENV_KWARGS)

    def compare() -> list[th.Tensor]:
        envs.seed(7)
        memoised = _rollout_logits(policy, envs, 4, memo=True)
        envs.seed(7)
        for a, b in zip(memoised, _rollout_logits(policy, envs, 4, memo=False), strict=True):
            th.testing.assert_close(a, b)
        return memoised

    before = compare()
    assert extractor._memo._entries, "the rollout should have filled the memo"
    # An in-place change of the pointer keys (outside the extractor) or of a decoder layer must not be served stale.
    for module in (policy.action_net.key, extractor.decoder[0].key_value):
        with th.no_grad():
            module.weight.mul_(1.5)
        assert not th.allclose(compare()[0], before[0])


def test_planner_plans_on_its_thread_count_and_restores_torch_s():
    policy = make_policy(ENV_KWARGS, TINY_POLICY)
    env = UavDataCollectionEnv(**ENV_KWARGS)
    instance = env.sample_instance(seed=1)
    seen = []
    original, before = th.set_num_threads, th.get_num_threads()
    original(2)
    try:
        th.set_num_threads = lambda n: (seen.append(n), original(n))[1]
        one = LearnedPlanner(policy, ENV_KWARGS).solve(instance, env)
        untouched = LearnedPlanner(policy, ENV_KWARGS, threads=None).solve(instance, env)
    finally:
        th.set_num_threads = original
        restored = th.get_num_threads()
        original(before)
    assert seen == [1, 2] and restored == 2  # one thread for the rollouts, then torch's setting back
    assert one == untouched
    with pytest.raises(ValueError, match="threads must be None or an integer >= 1"):
        LearnedPlanner(policy, ENV_KWARGS, threads=0)
