"""Every named architecture, every registered built-in encoder and every shipped checkpoint builds the model it built
before the encoder registry and ``features_extractor_kwargs``: the same parameter count and, for the same seed and
input, the same outputs.

``tests/data/model_fingerprints.json`` was written by these functions on the code before that change (issue 38);
a difference here means a model, a checkpoint's planner or a published number changed.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from armait.checkpoints import (
    MEC_CONTINUOUS_SHIPPED,
    MEC_SHIPPED,
    SECTOR_SHIPPED,
    SHIPPED,
    load_mec_continuous_planner,
    load_mec_planner,
    load_planner,
    shipped_path,
)
from armait_envs.data_collection import UavDataCollectionEnv
from armait_envs.mec import UavMecEnv
from armait_envs.mec_actions import DisplacementActions
from armait_policies.architectures import load_architecture_rules
from armait_policies.encoders import ENCODERS, build_encoder
from sb3_tgrpo.policies import MaitPolicy

FINGERPRINTS = json.loads((Path(__file__).parent / "data" / "model_fingerprints.json").read_text(encoding="utf-8"))
RULES = load_architecture_rules()


def fixed_observation(space: spaces.Dict, batch: int = 2) -> dict[str, th.Tensor]:
    """A seeded batch that every Dict observation space of the project takes: every stop real and allowed."""
    generator = th.Generator().manual_seed(0)
    observation = {}
    for key, sub in space.spaces.items():
        shape = (batch, *sub.shape)
        if key in ("node_mask", "action_mask"):
            observation[key] = th.ones(shape)
        elif key == "step":
            observation[key] = th.zeros(shape)
        else:
            observation[key] = th.rand(shape, generator=generator)
    return observation


def policy_fingerprint(policy: Any) -> dict[str, Any]:
    """The parameter count and the greedy actions and their log-probabilities on :func:`fixed_observation`, on one
    thread (the order of a float32 reduction, and so its last bits, may depend on the thread count)."""
    threads = th.get_num_threads()
    th.set_num_threads(1)
    try:
        with th.no_grad():
            actions, _, log_prob = policy(fixed_observation(policy.observation_space), deterministic=True)
    finally:
        th.set_num_threads(threads)
    return {
        "params": sum(parameter.numel() for parameter in policy.parameters()),
        "actions": actions.double().flatten().tolist(),
        "log_prob": log_prob.double().flatten().tolist(),
    }


def assert_same_policy(found: dict[str, Any], expected: dict[str, Any]) -> None:
    """Equal up to float32 rounding: the recorded outputs came from another thread count (1.7e-6 apart on an action of
    0.018 seen); a changed model moves them by orders of magnitude more."""
    assert found["params"] == expected["params"]
    np.testing.assert_allclose(found["actions"], expected["actions"], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(found["log_prob"], expected["log_prob"], rtol=1e-5, atol=1e-4)


def test_the_fingerprints_cover_every_architecture_encoder_and_checkpoint() -> None:
    assert set(FINGERPRINTS["architectures"]) == set(RULES.architectures)
    assert set(FINGERPRINTS["encoders"]) == set(ENCODERS)
    assert set(FINGERPRINTS["checkpoints"]) == {*SHIPPED, SECTOR_SHIPPED, MEC_SHIPPED, MEC_CONTINUOUS_SHIPPED}


@pytest.mark.parametrize("name", sorted(RULES.architectures))
def test_every_named_architecture_builds_the_same_model(name: str) -> None:
    """In the flat form the file writes; the per-instance ``pairs`` models on the MEC env, the others on data
    collection's."""
    kwargs = RULES.policy_kwargs(name)
    th.manual_seed(0)
    if kwargs.get("extractor_kwargs", {}).get("node_state") == "pairs":
        env: Any = DisplacementActions(UavMecEnv(n_ues=6, n_uavs=2, n_slots=3))
    else:
        env = UavDataCollectionEnv(construction="sequential", n_devices=6, n_uavs=2)
    policy = MaitPolicy(env.observation_space, env.action_space, lambda _: 0.0, **kwargs)
    assert_same_policy(policy_fingerprint(policy), FINGERPRINTS["architectures"][name])


@pytest.mark.parametrize("name", ENCODERS)
def test_every_built_in_encoder_builds_the_same_layers(name: str) -> None:
    generator = th.Generator().manual_seed(1)
    tokens = th.randn(2, 7, 32, generator=generator)
    mask = th.ones(2, 7, dtype=th.bool)
    mask[1, 5:] = False
    positions = th.rand(2, 7, 2, generator=generator)
    th.manual_seed(0)
    options = {"mamba_headdim": 16} if name == "mait" else {}
    encoder = build_encoder(name, d_model=32, n_heads=4, n_layers=2, **options)
    with th.no_grad():
        out = encoder(tokens, mask, positions).double()
    expected = FINGERPRINTS["encoders"][name]
    assert sum(parameter.numel() for parameter in encoder.parameters()) == expected["params"]
    # The plain sum cancels to near 0, so its float32 rounding is judged against the sum of magnitudes.
    assert abs(out.sum().item() - expected["sum"]) <= 1e-5 * expected["abs"]
    np.testing.assert_allclose(out.abs().sum().item(), expected["abs"], rtol=1e-5)


@pytest.mark.parametrize("name", [*sorted(SHIPPED), SECTOR_SHIPPED, MEC_SHIPPED, MEC_CONTINUOUS_SHIPPED])
def test_every_shipped_checkpoint_loads_its_flat_policy_kwargs_into_the_same_policy(name: str) -> None:
    """The checkpoints store ``policy_kwargs`` in the flat form; the policy they load into is the one trained."""
    if name == MEC_SHIPPED:
        planner: Any = load_mec_planner()
    elif name == MEC_CONTINUOUS_SHIPPED:
        planner = load_mec_continuous_planner()
    else:
        planner = load_planner(shipped_path(name), "greedy")
    assert_same_policy(policy_fingerprint(planner.policy), FINGERPRINTS["checkpoints"][name])
