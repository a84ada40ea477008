"""Plug T-GRPO and the armait envs into rl-zoo3's registries, the documented out-of-tree route.

rl-zoo3's ``train``, ``exp_manager`` and ``enjoy`` modules import the very same ``ALGOS``, ``HYPERPARAMS_SAMPLER``
and ``HYPERPARAMS_CONVERTER`` dict objects, so adding keys to them in place before the zoo parses its arguments is
all it takes (rl-zoo's "SBX" guide does the same).
"""

from __future__ import annotations

from pathlib import Path

from gymnasium.envs.registration import register, registry

#: ``train.py``'s defaults when ``--algo`` / ``--env`` are not given.
DEFAULT_ALGO = "tgrpo"
DEFAULT_ENV = "armait/UavDataCollection-v0"

#: The repository's rl-zoo hyperparameter files (``<algo>.yml``), the default ``--conf-file`` of ``train.py``.
ZOO_CONFIG_DIR = Path(__file__).resolve().parents[2] / "zoo_configs"

#: Case 2 at the paper's scale (Table IV: N = 500 IoT devices). rl-zoo keys hyperparameters by env id, so the two
#: scales of the data-collection env that ``zoo_configs`` tunes separately are two ids of one entry point.
DATA_COLLECTION_500_ID = "armait/UavDataCollection500-v0"
DATA_COLLECTION_500_KWARGS = {"n_devices": 500, "max_devices": 500}


def register_envs() -> None:
    """Register the armait envs (by importing :mod:`envs`), the N = 500 alias and highway-env's envs."""
    import envs

    if DATA_COLLECTION_500_ID not in registry:
        register(
            id=DATA_COLLECTION_500_ID,
            entry_point=envs.ENV_IDS["armait/UavDataCollection-v0"],
            kwargs=dict(DATA_COLLECTION_500_KWARGS),
        )
    # rl_zoo3.import_envs imports highway_env when it is installed (and patches np.float for it)
    import rl_zoo3.import_envs  # noqa: F401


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
