"""Optuna sampler and converter for T-GRPO with a MAIT policy, in rl-zoo3's ``HYPERPARAMS_SAMPLER`` format.

The study's main axis is MAIT's attention:Mamba layer ratio (paper Sec. III-B: attention layers for small fleets,
Mamba-2 layers for large ones), sampled on a 0.1 grid from 0 (all Mamba-2) to 1 (all attention). Next to it the
sampler draws the depth, the width and the T-GRPO update parameters. As in rl-zoo, the sampler records the raw
trial parameters and the converter turns them into constructor keyword arguments, so that ``--trial-id`` rebuilds
exactly what a trial trained.
"""

from __future__ import annotations

from typing import Any

import optuna

from sb3_tgrpo.buffers import splits_into_groups

#: attention_ratio grid: 0.0, 0.1, ..., 1.0 (the share of attention layers among the encoder layers).
ATTENTION_RATIO_STEP = 0.1
#: encoder depths, spanning the paper's recommendations (10 layers for Case 1, 15 for Case 2).
N_LAYERS_CHOICES = (4, 6, 8, 10, 12, 15)
#: model widths; every choice is divisible by MAIT's default number of heads.
D_MODEL_CHOICES = (32, 64, 128)
CLIP_RANGE_CHOICES = (0.1, 0.2, 0.3)


def group_size_choices(n_envs: int) -> list[int]:
    """The divisors of ``n_envs`` that make a group of at least two rollouts.

    A group of one has a zero group-relative advantage (its return equals its group mean), so it never learns.

    :param n_envs: number of parallel envs of the study (rl-zoo takes it from the YAML, it is not tuned).
    :return: the allowed group sizes, ascending.
    :raises ValueError: when ``n_envs`` has no divisor of at least two.
    """
    if n_envs < 2:
        raise ValueError(f"n_envs must be >= 2 for T-GRPO (a group needs two rollouts), got {n_envs}")
    return [size for size in range(2, n_envs + 1) if splits_into_groups(n_envs, size)]


def sample_tgrpo_params(
    trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]
) -> dict[str, Any]:
    """Sample T-GRPO + MAIT hyperparameters (rl-zoo3 sampler signature).

    :param trial: the Optuna trial.
    :param n_actions: size of a Box action space (unused: T-GRPO has no action noise).
    :param n_envs: number of parallel envs; ``group_size`` is drawn among its divisors.
    :param additional_args: rl-zoo's extra sampler arguments (unused).
    :return: constructor keyword arguments, see :func:`convert_tgrpo_params`.
    """
    trial.suggest_float("attention_ratio", 0.0, 1.0, step=ATTENTION_RATIO_STEP)
    trial.suggest_categorical("n_layers", N_LAYERS_CHOICES)
    trial.suggest_categorical("d_model", D_MODEL_CHOICES)
    trial.suggest_float("learning_rate", 1e-5, 1e-3, log=True)
    trial.suggest_categorical("group_size", group_size_choices(n_envs))
    trial.suggest_categorical("clip_range", CLIP_RANGE_CHOICES)
    trial.suggest_float("kl_coef", 1e-3, 0.3, log=True)
    return convert_tgrpo_params(trial.params)


def convert_tgrpo_params(params: dict[str, Any]) -> dict[str, Any]:
    """Turn a trial's raw parameters into T-GRPO constructor keyword arguments (rl-zoo3 converter signature).

    The architecture goes into ``policy_kwargs``; the experiment manager merges it over the YAML's
    ``policy_kwargs`` so the keys the study does not tune (heads, encoder, order, ...) keep their configured values.

    :param params: ``trial.params`` of a T-GRPO trial.
    :return: ``learning_rate``, ``group_size``, ``clip_range``, ``kl_coef`` and ``policy_kwargs``.
    :raises ValueError: naming a missing parameter.
    """
    missing = sorted(
        {"attention_ratio", "n_layers", "d_model", "learning_rate", "group_size", "clip_range", "kl_coef"} - set(params)
    )
    if missing:
        raise ValueError(f"trial parameters lack {missing}; is this a tgrpo study? got {sorted(params)}")
    return {
        "learning_rate": float(params["learning_rate"]),
        "group_size": int(params["group_size"]),
        "clip_range": float(params["clip_range"]),
        "kl_coef": float(params["kl_coef"]),
        "policy_kwargs": {
            # Optuna's stepped floats carry binary noise (0.30000000000000004); the grid is one decimal
            "attention_ratio": round(float(params["attention_ratio"]), 1),
            "n_layers": int(params["n_layers"]),
            "d_model": int(params["d_model"]),
        },
    }
