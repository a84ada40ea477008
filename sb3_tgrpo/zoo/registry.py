"""Plug T-GRPO and the armait envs into rl-zoo3's registries, the documented out-of-tree route.

rl-zoo3's ``train``, ``exp_manager`` and ``enjoy`` modules import the very same ``ALGOS``, ``HYPERPARAMS_SAMPLER``
and ``HYPERPARAMS_CONVERTER`` dict objects, so adding keys to them in place before the zoo parses its arguments is
all it takes (rl-zoo's "SBX" guide does the same).
"""

from __future__ import annotations

from pathlib import Path

#: ``train.py``'s defaults when ``--algo`` / ``--env`` are not given.
DEFAULT_ALGO = "tgrpo"
DEFAULT_ENV = "armait/UavDataCollection-v0"

#: The repository's rl-zoo hyperparameter files (``<algo>.yml``), the default ``--conf-file`` of ``train.py``.
ZOO_CONFIG_DIR = Path(__file__).resolve().parents[2] / "zoo_configs"


def register_envs() -> None:
    """Register the armait envs (importing :mod:`envs` registers them, the N = 500 alias included) and highway-env's."""
    # rl_zoo3.import_envs imports highway_env when it is installed (and patches np.float for it)
    import rl_zoo3.import_envs  # noqa: F401

    import envs  # noqa: F401


def register_algos() -> None:
    """Add ``tgrpo`` to rl-zoo3's ``ALGOS``, ``HYPERPARAMS_SAMPLER`` and ``HYPERPARAMS_CONVERTER``."""
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import ALGOS

    from sb3_tgrpo.tgrpo import TGRPO
    from sb3_tgrpo.zoo.samplers import convert_tgrpo_params, sample_tgrpo_params

    ALGOS["tgrpo"] = TGRPO
    HYPERPARAMS_SAMPLER["tgrpo"] = sample_tgrpo_params
    HYPERPARAMS_CONVERTER["tgrpo"] = convert_tgrpo_params


def register_zoo() -> None:
    """Everything ``train.py``, ``enjoy.py`` and ``armait tune`` need registered; safe to call repeatedly."""
    register_envs()
    register_algos()
