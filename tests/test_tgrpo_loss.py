"""The T-GRPO loss on a fixed batch against an independent float64 transcription of eqs. 22-29."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.distributions import Distribution
from stable_baselines3.common.env_util import make_vec_env
from test_tgrpo_learning import MaskedAssignmentEnv

from sb3_tgrpo import TGRPO
from sb3_tgrpo.kl import distribution_params, has_analytic_kl

pytestmark = pytest.mark.filterwarnings("ignore:n_steps=.*max_episode_steps")

GAMMA, DELTA, CLIP, KL_COEF = 0.97, 1e-6, 0.2, 0.3


def _collect_round(model: TGRPO) -> None:
    _, callback = model._setup_learn(10_000, None)
    assert model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)


def _head(policy, obs: th.Tensor | dict) -> th.Tensor:
    """The raw output of the actor (logits, or the Gaussian mean), computed from the networks directly."""
    return policy.action_net(policy.mlp_extractor.forward_actor(policy.extract_features(obs)))


def _perturb(policy, scale: float = 0.05) -> None:
    generator = th.Generator().manual_seed(123)
    with th.no_grad():
        for parameter in policy.parameters():
            parameter.add_(scale * th.randn(parameter.shape, generator=generator))


def _log_softmax_masked(logits: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    if mask is not None:
        logits = np.where(mask, logits, -np.inf)
    shifted = logits - logits.max()
    return shifted - math.log(np.exp(shifted).sum())


def _categorical_kl(old_logp: np.ndarray, new_logp: np.ndarray) -> float:
    p = np.exp(old_logp)
    return float(np.where(p > 0, p * (old_logp - np.where(p > 0, new_logp, 0.0)), 0.0).sum())


def _reference_loss(model: TGRPO, step_terms, aggregation: str) -> float:
    """-1/G sum_j sum_t L_t^(j) + lambda/G sum_j sum_t KL (eqs. 28-29), averaged over the groups."""
    buffer = model.rollout_buffer
    rewards, valid = buffer.rewards.astype(np.float64), buffer.valid
    n_envs, group_size = model.n_envs, model.group_size
    lengths = valid.sum(axis=0)
    assert np.all(valid == (np.arange(buffer.buffer_size)[:, None] < lengths[None, :]))  # a prefix per env
    returns = [sum(GAMMA**t * rewards[t, e] for t in range(lengths[e])) for e in range(n_envs)]  # eq. 22
    advantages = []
    for g in range(n_envs // group_size):
        group = returns[g * group_size : (g + 1) * group_size]
        mu = sum(group) / group_size  # eq. 23
        sigma = math.sqrt(sum((r - mu) ** 2 for r in group) / group_size + DELTA)  # eq. 24
        advantages += [(r - mu) / sigma for r in group]  # eq. 25

    total_surrogate = total_kl = total_entropy = 0.0
    for e in range(n_envs):
        for t in range(lengths[e]):
            new_logp, old_logp, kl, entropy = step_terms(t, e)
            ratio = math.exp(new_logp - old_logp)  # eq. 26
            clipped = min(max(ratio, 1 - CLIP), 1 + CLIP)
            total_surrogate += min(ratio * advantages[e], clipped * advantages[e])  # eq. 27
            total_kl += kl
            total_entropy += entropy
    # eq. 28: 1/G per group, averaged over the n_envs / G groups; the "token" option: the mean over valid steps
    norm = n_envs if aggregation == "trajectory" else int(lengths.sum())
    return (-total_surrogate + KL_COEF * total_kl - model.ent_coef * total_entropy) / norm


def _model_loss(model: TGRPO) -> float:
    buffer = model.rollout_buffer
    (batch,) = list(buffer.get(batch_size=None))
    loss, _ = model.compute_loss(batch, CLIP, buffer.n_valid / model.n_envs)
    return loss.item()


def _make(env_id_or_cls, n_envs: int, group_size: int, **kwargs) -> TGRPO:
    env = make_vec_env(env_id_or_cls, n_envs=n_envs, seed=0)
    policy = "MultiInputPolicy" if env_id_or_cls is MaskedAssignmentEnv else "MlpPolicy"
    kwargs.setdefault("n_steps", 40)
    return TGRPO(
        policy,
        env,
        gamma=GAMMA,
        std_delta=DELTA,
        clip_range=CLIP,
        kl_coef=KL_COEF,
        group_size=group_size,
        seed=0,
        policy_kwargs=dict(net_arch=[16]),
        **kwargs,
    )


@pytest.mark.parametrize("aggregation", ["trajectory", "token"])
@pytest.mark.parametrize("kl_estimator", ["auto", "k3"])
@pytest.mark.parametrize("ent_coef", [0.0, 0.05])
def test_discrete_loss_matches_eqs_26_to_29(aggregation: str, kl_estimator: str, ent_coef: float) -> None:
    model = _make("CartPole-v1", 4, 2, loss_aggregation=aggregation, kl_estimator=kl_estimator, ent_coef=ent_coef)
    _collect_round(model)
    buffer = model.rollout_buffer
    obs = th.as_tensor(buffer.observations)
    with th.no_grad():
        old_logits = _head(model.policy, obs.reshape(-1, 4)).reshape(*obs.shape[:2], 2).double().numpy()
        _perturb(model.policy)
        new_logits = _head(model.policy, obs.reshape(-1, 4)).reshape(*obs.shape[:2], 2).double().numpy()

    def step_terms(t: int, e: int):
        a = int(buffer.actions[t, e, 0])
        old_logp, new_logp = _log_softmax_masked(old_logits[t, e], None), _log_softmax_masked(new_logits[t, e], None)
        np.testing.assert_allclose(buffer.log_probs[t, e], old_logp[a], rtol=1e-5, atol=1e-6)
        ratio = math.exp(new_logp[a] - old_logp[a])
        kl = _categorical_kl(old_logp, new_logp) if kl_estimator == "auto" else (ratio - 1) - math.log(ratio)
        entropy = -float((np.exp(new_logp) * new_logp).sum())
        return new_logp[a], old_logp[a], kl, entropy

    expected = _reference_loss(model, step_terms, aggregation)
    assert abs(expected) > 1e-3  # the check is not trivially 0 == 0
    np.testing.assert_allclose(_model_loss(model), expected, rtol=2e-5, atol=1e-6)


@pytest.mark.parametrize("kl_estimator", ["auto", "k3"])
def test_squashed_gaussian_loss_matches_eqs_26_to_29(kl_estimator: str) -> None:
    model = _make("Pendulum-v1", 4, 2, n_steps=30, kl_estimator=kl_estimator)
    _collect_round(model)
    buffer = model.rollout_buffer
    obs = th.as_tensor(buffer.observations).reshape(-1, 3)
    u = buffer.gaussian_actions.astype(np.float64)
    np.testing.assert_allclose(buffer.actions, np.tanh(u), rtol=1e-5, atol=1e-6)  # stored a = tanh(u)
    with th.no_grad():
        old_mean = _head(model.policy, obs).reshape(*u.shape).double().numpy()
        old_std = float(model.policy.log_std.exp().item())
        _perturb(model.policy)
        new_mean = _head(model.policy, obs).reshape(*u.shape).double().numpy()
        new_std = float(model.policy.log_std.exp().item())

    def log_density(x: float, mean: float, std: float, a: float) -> float:
        gaussian = -0.5 * ((x - mean) / std) ** 2 - math.log(std) - 0.5 * math.log(2 * math.pi)
        return gaussian - math.log(1 - a**2 + 1e-6)  # tanh change of variables, as SB3 writes it

    def step_terms(t: int, e: int):
        x, a = u[t, e, 0], float(buffer.actions[t, e, 0])
        old_logp = log_density(x, old_mean[t, e, 0], old_std, a)
        new_logp = log_density(x, new_mean[t, e, 0], new_std, a)
        np.testing.assert_allclose(buffer.log_probs[t, e], old_logp, rtol=1e-4, atol=1e-4)
        ratio = math.exp(new_logp - old_logp)
        if kl_estimator == "auto":  # closed-form KL of the pre-tanh Gaussians (invariant under tanh)
            mean_gap = old_mean[t, e, 0] - new_mean[t, e, 0]
            kl = math.log(new_std / old_std) + (old_std**2 + mean_gap**2) / (2 * new_std**2) - 0.5
        else:
            kl = (ratio - 1) - math.log(ratio)
        return new_logp, old_logp, kl, 0.0

    expected = _reference_loss(model, step_terms, "trajectory")
    assert abs(expected) > 1e-3
    np.testing.assert_allclose(_model_loss(model), expected, rtol=1e-4, atol=1e-5)


def test_masked_multidiscrete_loss_matches_eqs_26_to_29() -> None:
    model = _make(MaskedAssignmentEnv, 4, 2, n_steps=8)
    _collect_round(model)
    buffer = model.rollout_buffer
    masks = buffer.observations["action_mask"].astype(bool)
    flat_obs = {key: th.as_tensor(value).reshape(-1, *value.shape[2:]) for key, value in buffer.observations.items()}
    with th.no_grad():
        old_logits = _head(model.policy, flat_obs).reshape(*masks.shape).double().numpy()
        _perturb(model.policy)
        new_logits = _head(model.policy, flat_obs).reshape(*masks.shape).double().numpy()
    picked = np.take_along_axis(masks, buffer.actions.astype(int)[..., None], axis=-1)
    assert np.all(picked[buffer.valid])  # a masked-out slot is never sampled

    def step_terms(t: int, e: int):
        new_total = old_total = kl = 0.0
        for agent in range(masks.shape[2]):
            a = int(buffer.actions[t, e, agent])
            old_logp = _log_softmax_masked(old_logits[t, e, agent], masks[t, e, agent])
            new_logp = _log_softmax_masked(new_logits[t, e, agent], masks[t, e, agent])
            old_total, new_total = old_total + old_logp[a], new_total + new_logp[a]
            kl += _categorical_kl(old_logp, new_logp)
        return new_total, old_total, kl, 0.0

    expected = _reference_loss(model, step_terms, "trajectory")
    assert abs(expected) > 1e-3
    np.testing.assert_allclose(_model_loss(model), expected, rtol=2e-5, atol=1e-6)


def test_unknown_distribution_falls_back_to_k3() -> None:
    class PointerLike(Distribution):
        def proba_distribution_net(self, *args, **kwargs):
            return None

        def proba_distribution(self, *args, **kwargs):
            return self

        def log_prob(self, x):
            return x

        def entropy(self):
            return None

        def sample(self):
            return th.zeros(1)

        def mode(self):
            return th.zeros(1)

        def actions_from_params(self, *args, **kwargs):
            return th.zeros(1)

        def log_prob_from_params(self, *args, **kwargs):
            return th.zeros(1), th.zeros(1)

    assert not has_analytic_kl(PointerLike())
    assert distribution_params(PointerLike()) is None
    assert not has_analytic_kl(None)
