"""Bounds of the command line's budgets (seeds, counts, seconds, workers), checked before anything is built.

Each check raises a ``ValueError`` naming the option and the value (``armait <command>: error: ...``, exit status 2).
The recipe settings ``--set`` changes are bounded in :mod:`armait.recipes`; docs/limits.md lists every bound.
"""

from __future__ import annotations

import math
import os
import warnings
from typing import Any

#: The largest seed: numpy's legacy generator (which SB3 and rl-zoo seed) takes seeds below 2^32.
MAX_SEED = 2**32 - 1
#: The longest search a ``--time-limit`` (or ``--pyvrp-s``) gives one instance: a day. Beyond it a deadline is as
#: good as none, and ``inf`` or 1e308 would let PyVRP search for ever.
MAX_TIME_LIMIT_S = 86_400.0
#: The most env steps of one training run (``--timesteps``, ``--chunk``): armait_rag.spec's bound of ``n_timesteps``.
MAX_TIMESTEPS = 10**10
#: The most held-out instances ``armait run --instances`` flies (each is flown by every planner, PyVRP included).
MAX_RUN_INSTANCES = 1000
#: The most training seeds of one ``armait reproduce`` (each multiplies the experiment's units).
MAX_REPRODUCE_SEEDS = 1000
#: The most units ``armait reproduce --workers`` runs at once (each is a process with its own torch).
MAX_WORKERS = 256
#: The most torch threads a command takes (``--threads``).
MAX_THREADS = 1024


class OversubscriptionWarning(UserWarning):
    """More workers than this machine has cores: they share the cores and each runs slower (a warning, not an
    error: a machine may be meant to be shared)."""


def usable_cores() -> int:
    """The cores this process may run on (its affinity mask, which a container or ``taskset`` narrows)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def check_integer(value: Any, option: str, low: int, high: int) -> int:
    """Refuse a value that is not an integer in ``[low, high]``.

    :param value: the value given.
    :param option: the option that gave it (``--instances``), for the message.
    :param low: the smallest value accepted.
    :param high: the largest value accepted.
    :return: the value.
    :raises ValueError: naming the option, the value and the bounds.
    """
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ValueError(f"{option} must be an integer in [{low:,}, {high:,}], got {value!r}")
    return value


def check_seed(value: Any, option: str = "--seed") -> int:
    """Refuse a seed outside ``[0, MAX_SEED]`` (a negative one gave "unexpected TypeError" deep in numpy).

    :param value: the seed.
    :param option: the option that gave it.
    :return: the seed.
    :raises ValueError: naming the option and the value.
    """
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_SEED:
        raise ValueError(f"{option} must be an integer in [0, 2^32 - 1], got {value!r}")
    return value


def check_seconds(value: Any, option: str, high: float = MAX_TIME_LIMIT_S) -> float:
    """Refuse a time budget that is not a finite number of seconds in ``(0, high]``.

    :param value: the seconds.
    :param option: the option that gave them (``--time-limit``).
    :param high: the longest budget accepted.
    :return: the seconds as a float.
    :raises ValueError: naming the option and the value.
    """
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value)
        or not 0 < value <= high
    ):
        raise ValueError(f"{option} must be a number of seconds in (0, {high:g}], got {value!r}")
    return float(value)


def check_workers(value: Any, option: str = "--workers", local: bool = True) -> int:
    """Refuse a worker count outside ``[1, MAX_WORKERS]``, and warn when more workers than cores run here.

    :param value: the worker count.
    :param option: the option that gave it.
    :param local: whether the workers run on this machine (not on a cluster), so its cores bound them.
    :return: the count.
    :raises ValueError: naming the option and the value.
    """
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{option} must be >= 1, got {value!r}")
    if value > MAX_WORKERS:
        raise ValueError(f"{option} {value} is above its upper bound {MAX_WORKERS}")
    cores = usable_cores()
    if local and value > cores:
        warnings.warn(
            f"{option} {value} runs {value} units at once on {cores} core{'s' * (cores != 1)}: they share the cores, "
            f"so they finish no sooner than with {option} {cores}, and each holds its own memory",
            OversubscriptionWarning,
            stacklevel=2,
        )
    return value
