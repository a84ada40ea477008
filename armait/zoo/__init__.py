"""The rl-baselines3-zoo layer of the application: ``armait train``/``train.py`` with T-GRPO registered,
literal-only hyperparameter files, Optuna studies over MAIT's attention:Mamba layer ratio (``armait tune``) and
replay plots (``armait enjoy``/``enjoy.py``).

Importing this package is cheap and must stay so: ``armait_rag`` imports :mod:`armait.zoo.hyperparams`, a leaf module.
:func:`~armait.zoo.registry.register_zoo` does the registration.
"""

from armait.zoo.hyperparams import check_literal, dump_hyperparams, load_hyperparams

__all__ = ["check_literal", "dump_hyperparams", "load_hyperparams"]
