"""KL divergence to the behaviour (old) policy for the penalty of eq. 29: analytic where possible, k3 otherwise.

The old distribution is not kept as a network: during the rollout the algorithm stores a flat tensor of its
parameters per step (:func:`distribution_params`), and at train time :func:`analytic_kl` rebuilds it and compares it
with the current distribution on the same observations. Distributions this module does not know (for example an
autoregressive pointer head) give ``None`` here, and the algorithm falls back to :func:`k3_kl`.
"""

from __future__ import annotations

import torch as th
from sb3_contrib.common.maskable.distributions import (
    MaskableCategoricalDistribution,
    MaskableMultiCategoricalDistribution,
)
from stable_baselines3.common.distributions import (
    BernoulliDistribution,
    CategoricalDistribution,
    DiagGaussianDistribution,
    Distribution,
    MultiCategoricalDistribution,
)
from torch.distributions import Bernoulli, Normal, kl_divergence

# sb3-contrib's masked distributions keep their masks inside the logits (masked entries at -1e8, probability 0);
# MaskableBernoulliDistribution is a MaskableMultiCategoricalDistribution with two outcomes per bit.
_CATEGORICAL = (CategoricalDistribution, MaskableCategoricalDistribution)
_MULTI_CATEGORICAL = (MultiCategoricalDistribution, MaskableMultiCategoricalDistribution)


def _components(dist: Distribution) -> list[th.distributions.Categorical]:
    """The per-dimension categoricals of a multi-categorical (sb3-contrib names the list ``distributions``)."""
    return dist.distributions if isinstance(dist, MaskableMultiCategoricalDistribution) else dist.distribution


def has_analytic_kl(dist: Distribution | None) -> bool:
    """Whether :func:`analytic_kl` knows ``dist``'s class (otherwise the k3 estimator is used).

    :param dist: a policy's ``action_dist`` (``None`` if the policy has none).
    """
    return isinstance(dist, (DiagGaussianDistribution, *_CATEGORICAL, *_MULTI_CATEGORICAL, BernoulliDistribution))


def distribution_params(dist: Distribution) -> th.Tensor | None:
    """Flat per-sample parameters from which :func:`analytic_kl` can rebuild ``dist`` later.

    :param dist: an SB3 distribution after ``proba_distribution`` (and masking) was applied.
    :return: a ``(batch, n_params)`` tensor (detached), or ``None`` if the distribution has no analytic KL here.
    """
    if isinstance(dist, DiagGaussianDistribution):  # also SquashedDiagGaussianDistribution (see analytic_kl)
        normal = dist.distribution
        return th.cat([normal.loc, normal.scale], dim=-1).detach()
    if isinstance(dist, _CATEGORICAL):
        return dist.distribution.logits.detach()  # torch normalises logits to log-probabilities
    if isinstance(dist, _MULTI_CATEGORICAL):
        return th.cat([component.logits for component in _components(dist)], dim=-1).detach()
    if isinstance(dist, BernoulliDistribution):
        return dist.distribution.logits.detach()
    return None


def _categorical_kl(old_log_probs: th.Tensor, new_log_probs: th.Tensor) -> th.Tensor:
    """KL(p_old || p_new) = sum_k p_old(k) (log p_old(k) - log p_new(k)); masked entries have p_old = 0 exactly."""
    return (old_log_probs.exp() * (old_log_probs - new_log_probs)).sum(dim=-1)


def analytic_kl(old_params: th.Tensor, dist: Distribution) -> th.Tensor | None:
    """Per-sample ``KL(pi_old(.|s) || pi_theta(.|s))`` of eq. 29, in closed form.

    :param old_params: the tensor :func:`distribution_params` returned for the old policy on the same observations.
    :param dist: the current policy's distribution on those observations (same class as the old one).
    :return: a ``(batch,)`` tensor, or ``None`` if this distribution has no analytic KL here.
    """
    if isinstance(dist, DiagGaussianDistribution):
        # For the squashed Gaussian this is the KL of the pre-tanh Gaussians: the KL divergence is invariant under
        # the same bijection (tanh) applied to both distributions, so no sampling is needed.
        loc, scale = th.chunk(old_params, 2, dim=-1)
        return kl_divergence(Normal(loc, scale), dist.distribution).sum(dim=-1)
    if isinstance(dist, _CATEGORICAL):
        return _categorical_kl(old_params, dist.distribution.logits)
    if isinstance(dist, _MULTI_CATEGORICAL):
        new_components = _components(dist)
        old_components = th.split(old_params, [component.logits.shape[-1] for component in new_components], dim=-1)
        return sum(_categorical_kl(old, new.logits) for old, new in zip(old_components, new_components, strict=True))
    if isinstance(dist, BernoulliDistribution):
        return kl_divergence(Bernoulli(logits=old_params), dist.distribution).sum(dim=-1)
    return None


def k3_kl(log_prob: th.Tensor, old_log_prob: th.Tensor) -> th.Tensor:
    """Schulman's k3 estimator of ``KL(pi_old || pi_theta)`` from actions sampled by pi_old.

    With ``r = pi_theta(a|s) / pi_old(a|s)``, ``(r - 1) - log r`` is non-negative and unbiased for the KL in the
    direction of eq. 29 (samples come from pi_old).

    :param log_prob: log pi_theta(a|s) of the stored actions.
    :param old_log_prob: log pi_old(a|s) stored at rollout time.
    :return: per-sample estimates.
    """
    log_ratio = log_prob - old_log_prob
    return th.expm1(log_ratio) - log_ratio
