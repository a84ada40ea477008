"""The private internals of Stable-Baselines3, rl-zoo3 and PyVRP that the project relies on.

pyproject.toml caps these packages below their next minor release; when a cap is raised, this file says at once which
internal moved, instead of a training run failing deep inside a round.
"""

from __future__ import annotations

import inspect

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from sb3_tgrpo.tgrpo import set_reset_seeds


def test_vec_env_reset_consumes_the_private_per_env_seed_list():
    """T-GRPO's group starts write ``VecEnv._seeds`` (SB3 has no public per-env seed list)."""
    envs = DummyVecEnv([lambda: gym.make("CartPole-v1")] * 3)
    assert isinstance(envs._seeds, list) and len(envs._seeds) == 3
    set_reset_seeds(envs, [5, 5, 9])
    first = envs.reset()
    np.testing.assert_array_equal(first[0], first[1])
    assert not np.array_equal(first[0], first[2])
    set_reset_seeds(envs, [5, 5, 9])
    np.testing.assert_array_equal(envs.reset(), first)
    assert "_seeds" in inspect.getsource(SubprocVecEnv.reset)


def test_rl_zoo_experiment_manager_hooks_keep_their_signatures():
    """``armait.zoo.experiment`` overrides these ``ExperimentManager`` methods and swaps ``train``'s global."""
    import rl_zoo3.train
    from rl_zoo3.exp_manager import ExperimentManager

    expected = {
        "_preprocess_hyperparams": ["self", "hyperparams"],
        "_preprocess_action_noise": ["self", "hyperparams", "saved_hyperparams", "env"],
        "_save_config": ["self", "saved_hyperparams"],
        "_create_sampler": ["self", "sampler_method"],
        "_create_pruner": ["self", "pruner_method"],
    }
    for name, parameters in expected.items():
        assert list(inspect.signature(getattr(ExperimentManager, name)).parameters) == parameters, name
    assert rl_zoo3.train.ExperimentManager is ExperimentManager


def test_pyvrp_local_search_api():
    """``armait_envs.solvers.RoutePolisher`` builds PyVRP's local search by hand, as ``pyvrp.solve`` does."""
    from pyvrp.search import LocalSearch, PerturbationParams

    assert list(inspect.signature(LocalSearch.__init__).parameters) == [
        "self",
        "data",
        "rng",
        "neighbours",
        "perturbation_manager",
    ]
    assert list(inspect.signature(LocalSearch.__call__).parameters) == [
        "self",
        "solution",
        "cost_evaluator",
        "exhaustive",
    ]
    PerturbationParams(0, 0)


def test_a_new_learning_rate_takes_effect_through_setup_lr_schedule():
    """``armait.training`` sets a chunk's step size with ``model.learning_rate = r; model._setup_lr_schedule()``."""
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", "CartPole-v1", n_steps=16, batch_size=16, learning_rate=1e-3, device="cpu")
    model.learning_rate = 2.5e-4
    model._setup_lr_schedule()
    assert model.lr_schedule(1.0) == model.lr_schedule(0.0) == 2.5e-4
