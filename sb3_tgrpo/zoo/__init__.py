"""rl-baselines3-zoo integration: ``train.py``/``enjoy.py`` with T-GRPO registered, literal-only hyperparameter
files, Optuna studies over MAIT's attention:Mamba layer ratio and the ``armait tune``/``armait enjoy`` commands.

Importing this package is cheap; :func:`~sb3_tgrpo.zoo.registry.register_zoo` does the registration.
"""

from sb3_tgrpo.zoo.hyperparams import check_literal, dump_hyperparams, load_hyperparams

__all__ = ["check_literal", "dump_hyperparams", "load_hyperparams"]
