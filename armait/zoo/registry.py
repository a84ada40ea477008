"""Plug T-GRPO and the armait envs into rl-zoo3's registries, the documented out-of-tree route.

rl-zoo3's ``train``, ``exp_manager`` and ``enjoy`` modules import the very same ``ALGOS``, ``HYPERPARAMS_SAMPLER``
and ``HYPERPARAMS_CONVERTER`` dict objects, so adding keys to them in place before the zoo parses its arguments is
all it takes (rl-zoo's "SBX" guide does the same).
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

#: ``train.py``'s defaults when ``--algo`` / ``--env`` are not given.
DEFAULT_ALGO = "tgrpo"
DEFAULT_ENV = "armait/UavDataCollection-v0"

#: The shipped hyperparameter files, package data of the top-level :mod:`zoo_configs` (rl-zoo reads them by path, so
#: the package must live on disk, as pip installs it, not in a zip).
ZOO_CONFIG_DIR = Path(str(resources.files("zoo_configs")))

#: The environment variable that names another folder of ``<algo>.yml`` files for the default ``--conf-file``.
ZOO_CONFIGS_ENV = "ARMAIT_ZOO_CONFIGS"


def zoo_config_dir() -> Path:
    """The folder of rl-zoo hyperparameter files (``<algo>.yml``) that gives ``train.py`` its default ``--conf-file``.

    ``$ARMAIT_ZOO_CONFIGS`` when it is set, else the files of the top-level ``zoo_configs`` package, which a checkout,
    an editable install and a wheel all hold at the same place.

    :return: the folder.
    :raises ValueError: when ``$ARMAIT_ZOO_CONFIGS`` is set but is not a folder.
    """
    explicit = os.environ.get(ZOO_CONFIGS_ENV)
    if explicit:
        path = Path(explicit).expanduser()
        if not path.is_dir():
            raise ValueError(f"{ZOO_CONFIGS_ENV}={explicit!r} is not a folder of <algo>.yml files")
        return path
    return ZOO_CONFIG_DIR


def register_envs() -> None:
    """Register the armait envs (importing :mod:`envs` registers them, the N = 500 alias included) and highway-env's."""
    # rl_zoo3.import_envs imports highway_env when it is installed (and patches np.float for it)
    import rl_zoo3.import_envs  # noqa: F401

    import armait_envs  # noqa: F401


def register_algos() -> None:
    """Add ``tgrpo`` to rl-zoo3's ``ALGOS``, ``HYPERPARAMS_SAMPLER`` and ``HYPERPARAMS_CONVERTER``."""
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import ALGOS

    from armait.zoo.samplers import convert_tgrpo_params, sample_tgrpo_params
    from sb3_tgrpo.tgrpo import TGRPO

    ALGOS["tgrpo"] = TGRPO
    HYPERPARAMS_SAMPLER["tgrpo"] = sample_tgrpo_params
    HYPERPARAMS_CONVERTER["tgrpo"] = convert_tgrpo_params


def register_zoo() -> None:
    """Everything ``train.py``, ``enjoy.py`` and ``armait tune`` need registered; safe to call repeatedly."""
    register_envs()
    register_algos()
