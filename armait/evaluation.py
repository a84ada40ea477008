"""The evaluation protocol's instance seeds, shared by training, ``armait reproduce``, ``armait run`` and
``benchmarks/``.

Training rounds draw their instances from seeds below 2^31 - 1 (SB3's seeding of the vec envs). A training run's
validation instances are the seeds from :data:`VALIDATION_SEED` on, and every held-out comparison of the shipped
planners uses the seeds from :data:`HELD_OUT_SEED` on, so the three sets never meet (a run validates on at most 1,000
instances). ``armait run`` and ``armait demo`` compare on :func:`mission_instances`, drawn from the run's own
``--seed`` (from ``seed + 10_000`` on, apart from the seeds a run trained with that seed draws first).
"""

from __future__ import annotations

from typing import Any

VALIDATION_SEED = 2**31
HELD_OUT_SEED = 2**31 + 1000


def held_out_seeds(count: int) -> list[int]:
    """The seeds of the first ``count`` held-out instances."""
    return [HELD_OUT_SEED + k for k in range(count)]


def held_out_instances(env: Any, count: int) -> list[Any]:
    """The first ``count`` held-out instances of ``env`` (its ``sample_instance(seed)``)."""
    return [env.sample_instance(seed=seed) for seed in held_out_seeds(count)]


def validation_instances(env: Any, count: int) -> list[Any]:
    """The first ``count`` validation instances of ``env``."""
    return [env.sample_instance(seed=VALIDATION_SEED + k) for k in range(count)]


def mission_instances(env: Any, count: int, seed: int) -> list[Any]:
    """The ``count`` comparison instances of an ``armait run`` with ``--seed seed``: seeds ``seed + 10_000 + k``."""
    return [env.sample_instance(seed + 10_000 + k) for k in range(count)]
