"""The armait application layer, on top of the algorithm, policy, env and planner packages.

- :mod:`armait.cli`: the one ``armait`` command line;
- :mod:`armait.run` and :mod:`armait.pipeline`: the main job (plan, learned planner, comparison) and its report
  (:mod:`armait.report`);
- :mod:`armait.zoo`: the rl-baselines3-zoo layer (``armait train``/``tune``/``enjoy``), with its hyperparameter
  files in the top-level ``zoo_configs/`` package;
- trained planners: recipes, training runs, checkpoints and their inference search.

``sb3_tgrpo`` stays a pure SB3 algorithm package and ``armait_policies`` a pure policy package; this package puts them
to work on the case-study envs. None of ``armait_envs``, ``armait_rag``, ``armait_policies`` and ``sb3_tgrpo`` imports
this package (tests/test_layers.py); the command-line plumbing of the lower packages (output files, ``armait
plan``/``ingest``) lives here: :mod:`armait.outputs`, :mod:`armait.plan_cli`.
"""
