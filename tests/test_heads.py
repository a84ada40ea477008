"""MAIT output heads (eqs. 14-16) against naive references written here with ``torch.distributions``."""

from __future__ import annotations

import itertools
import math

import pytest
import torch as th

from armait_policies.attention import masked_mean
from armait_policies.heads import ConflictMaskedPointerDistribution, PointerHead


def random_case(batch: int, agents: int, stops: int, seed: int, p_allowed: float = 0.6):
    gen = th.Generator().manual_seed(seed)
    logits = 3.0 * th.randn(batch, agents, stops, generator=gen, dtype=th.float64)
    mask = th.rand(batch, agents, stops, generator=gen) < p_allowed
    mask[..., 0] = True  # the depot is always allowed, as in the discrete env
    return logits, mask


def reference_conditionals(logits, mask, actions):
    """Per-UAV torch Categoricals under the sequential conflict masks, built UAV by UAV (naive reference)."""
    batch, agents, _ = logits.shape
    dists = []
    for b in range(batch):
        taken: set[int] = set()
        row = []
        for m in range(agents):
            allowed = mask[b, m].clone()
            for stop in taken:
                allowed[stop] = False
            if not allowed.any():
                allowed = mask[b, m].clone()
            probs = th.softmax(logits[b, m].masked_fill(~allowed, -math.inf), dim=-1)
            row.append(th.distributions.Categorical(probs=probs))
            if int(actions[b, m]) != 0:
                taken.add(int(actions[b, m]))
        dists.append(row)
    return dists


def test_masked_stops_get_probability_zero_and_are_never_sampled():
    logits, mask = random_case(batch=64, agents=4, stops=9, seed=0)
    dist = ConflictMaskedPointerDistribution(4, 9).proba_distribution(logits, mask)
    for _ in range(5):
        actions = dist.sample()
        assert mask.gather(-1, actions.unsqueeze(-1)).all()
        probs = th.softmax(dist.conditional_logits(actions), dim=-1)
        assert th.all(probs[~mask] == 0.0)
    assert mask.gather(-1, dist.mode().unsqueeze(-1)).all()


@pytest.mark.parametrize("deterministic", [False, True])
def test_no_two_uavs_take_the_same_node_stop(deterministic):
    # Few allowed nodes and many UAVs, so conflicts are frequent; the depot (0) may be shared.
    gen = th.Generator().manual_seed(1)
    logits = th.randn(256, 5, 4, generator=gen)
    logits[..., 1] += 5.0  # every UAV prefers node stop 1
    mask = th.ones(256, 5, 4, dtype=th.bool)
    dist = ConflictMaskedPointerDistribution(5, 4).proba_distribution(logits, mask)
    actions = dist.get_actions(deterministic=deterministic)
    for row in actions.tolist():
        nodes = [stop for stop in row if stop != 0]
        assert len(nodes) == len(set(nodes)), row
    if deterministic:
        assert (actions[:, 0] == 1).all() and (actions[:, 1] != 1).all()


def test_log_prob_and_entropy_match_sequential_categoricals():
    logits, mask = random_case(batch=16, agents=3, stops=7, seed=2)
    dist = ConflictMaskedPointerDistribution(3, 7).proba_distribution(logits, mask)
    actions = dist.sample()
    log_prob = dist.log_prob(actions.double())  # buffers hand actions back as floats
    entropy = dist.entropy()
    ref = reference_conditionals(logits, mask, actions)
    ref_log_prob = th.stack([sum(d.log_prob(actions[b, m]) for m, d in enumerate(row)) for b, row in enumerate(ref)])
    ref_entropy = th.stack([sum(d.entropy() for d in row) for row in ref])
    th.testing.assert_close(log_prob, ref_log_prob, rtol=0, atol=1e-10)
    th.testing.assert_close(entropy, ref_entropy, rtol=0, atol=1e-10)


def test_entropy_estimator_is_unbiased_for_the_joint_entropy():
    # Exact joint entropy by enumerating all joint actions, against E_a[estimator(a)] under the same distribution.
    logits, mask = random_case(batch=2, agents=3, stops=4, seed=3, p_allowed=0.8)
    dist = ConflictMaskedPointerDistribution(3, 4).proba_distribution(logits, mask)
    joint = th.tensor(list(itertools.product(range(4), repeat=3)))
    for b in range(2):
        rows = ConflictMaskedPointerDistribution(3, 4).proba_distribution(
            logits[b : b + 1].expand(len(joint), -1, -1), mask[b : b + 1].expand(len(joint), -1, -1)
        )
        log_p = rows.log_prob(joint)
        p = log_p.exp()
        assert math.isclose(float(p.sum()), 1.0, abs_tol=1e-9)
        exact = -(p * th.where(p > 0, log_p, th.zeros_like(log_p))).sum()
        estimator = rows.entropy()  # evaluated at each enumerated joint action
        th.testing.assert_close((p * estimator).sum(), exact, rtol=0, atol=1e-9)
    assert dist.entropy().shape == (2,)


def test_fallback_when_conflicts_leave_no_stop():
    # No depot allowed: UAV 1 may only take node 2, which UAV 0 took; it falls back to the env's mask.
    logits = th.zeros(1, 2, 3)
    mask = th.tensor([[[False, False, True], [False, False, True]]])
    dist = ConflictMaskedPointerDistribution(2, 3).proba_distribution(logits, mask)
    assert dist.mode().tolist() == [[2, 2]]
    th.testing.assert_close(dist.log_prob(th.tensor([[2, 2]])), th.zeros(1))


def test_from_params_and_shape_checks():
    logits, mask = random_case(batch=4, agents=2, stops=5, seed=4)
    dist = ConflictMaskedPointerDistribution(2, 5)
    actions, log_prob = dist.log_prob_from_params(logits, mask)
    th.testing.assert_close(log_prob, dist.log_prob(actions))
    greedy = dist.actions_from_params(logits, mask, deterministic=True)
    assert th.equal(greedy, dist.mode())
    with pytest.raises(ValueError, match="logits"):
        dist.proba_distribution(logits[:, :1], mask)
    with pytest.raises(ValueError, match="mask"):
        dist.proba_distribution(logits, mask[..., :3])


def test_pointer_head_matches_hand_computation():
    gen = th.Generator().manual_seed(5)
    head = PointerHead(8, tanh_clipping=10.0).double()
    agents = th.randn(2, 3, 8, generator=gen, dtype=th.float64)
    stops = 4.0 * th.randn(2, 6, 8, generator=gen, dtype=th.float64)
    stop_mask = th.tensor([[True] * 6, [True] * 4 + [False] * 2])
    logits = head(agents, stops, stop_mask).detach()
    w_q, w_k = head.query.weight.detach(), head.key.weight.detach()
    for b in range(2):
        real = stops[b, stop_mask[b]]
        context = real.mean(0)
        for m in range(3):
            q = w_q @ th.cat([agents[b, m], context])
            for k in range(6):
                expected = 10.0 * math.tanh(float(q @ (w_k @ stops[b, k])) / math.sqrt(8))
                assert math.isclose(float(logits[b, m, k]), expected, abs_tol=1e-10)
    assert logits.abs().max() <= 10.0
    unclipped = PointerHead(8, tanh_clipping=0.0).double()
    unclipped.load_state_dict(head.state_dict())
    raw = unclipped(agents, stops, stop_mask).detach()
    th.testing.assert_close(logits, 10.0 * th.tanh(raw))
    with pytest.raises(ValueError, match="tanh_clipping"):
        PointerHead(8, tanh_clipping=-1.0)


def test_masked_mean_ignores_padding():
    tokens = th.tensor([[[1.0], [3.0], [100.0]]])
    assert masked_mean(tokens, th.tensor([[True, True, False]])).item() == 2.0


def test_pointer_saturation_counts_the_logits_at_the_tanh_clipping():
    """The stall diagnostic of train-planner: the share of clipped logits at ``|u| >= 0.99 C``, per forward."""
    from armait_policies.heads import PointerHead, pointer_saturation

    th.manual_seed(0)
    head = PointerHead(8, tanh_clipping=10.0)
    agents, stops, mask = th.randn(2, 3, 8), th.randn(2, 5, 8), th.ones(2, 5, dtype=th.bool)
    seen = []
    for scale in (1.0, 1e4):  # as initialised (none at the clipping), then the logits driven into it
        with th.no_grad():
            head.query.weight.mul_(scale)
        with pointer_saturation(head) as counts:
            logits = head(agents, stops, mask)
        expected = int((logits.abs() >= 9.9).sum())
        assert counts == [(expected, 30)]
        seen.append(expected)
    assert seen[0] == 0 and seen[1] >= 27
    assert head.saturation is None
    head(agents, stops, mask)  # outside the block nothing is counted
    assert len(counts) == 1
