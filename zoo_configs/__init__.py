"""The shipped rl-baselines3-zoo hyperparameter files (``<algo>.yml``), package data found through this package
(:func:`armait.zoo.registry.zoo_config_dir`), so a checkout, an editable install and a wheel read the same files."""
