"""The armait application layer: trained planners (recipes, training runs, checkpoints) and their inference search.

``sb3_tgrpo`` stays a pure SB3 algorithm package and ``armait_policies`` a pure policy package; this package puts them
to work on the case-study envs.
"""
