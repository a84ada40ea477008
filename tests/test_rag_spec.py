"""The design spec's model names are the policy's own: every registered encoder, every node state (``pairs``
included), read from the policy's modules when a spec is validated or its schema is made."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from armait_policies import encoders
from armait_policies.encoders import EncoderOptions, EncoderShape, TokenEncoder, register_encoder
from armait_policies.extractor import ENCODINGS, NODE_STATES
from armait_policies.ordering import ORDERS
from armait_rag.spec import ModelSpec, TrainingSpec, policy_names

BASE = {"head": "continuous_tanh", "n_layers": 2, "attention_ratio": 0.5, "d_model": 32, "n_heads": 4}


def test_the_names_are_the_policys() -> None:
    assert policy_names("encoder") == encoders.encoder_names()
    assert (policy_names("order"), policy_names("encoding"), policy_names("node_state")) == (
        ORDERS,
        ENCODINGS,
        NODE_STATES,
    )
    properties = ModelSpec.model_json_schema()["properties"]
    assert properties["encoder"]["enum"] == list(encoders.encoder_names())
    assert properties["encoding"]["enum"] == list(ENCODINGS)


@pytest.mark.parametrize("state", NODE_STATES)
def test_every_node_state_is_accepted(state: str) -> None:
    spec = ModelSpec.model_validate({**BASE, "extractor_kwargs": {"node_state": state}})
    assert spec.extractor_kwargs is not None and spec.extractor_kwargs.node_state == state


@pytest.mark.parametrize("state", ["mask", "pairs"])
def test_a_per_instance_node_state_needs_the_cached_encoding(state: str) -> None:
    with pytest.raises(ValidationError, match=f"node_state='{state}' needs encoding='cached', got 'per_step'"):
        ModelSpec.model_validate({**BASE, "encoding": "per_step", "extractor_kwargs": {"node_state": state}})


def test_every_registered_encoder_is_accepted_and_another_name_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in encoders.ENCODERS:
        assert ModelSpec.model_validate({**BASE, "encoder": name}).encoder == name
    monkeypatch.setattr(encoders, "_REGISTRY", dict(encoders._REGISTRY))

    @register_encoder("toy", EncoderOptions)
    def toy(shape: EncoderShape, options: EncoderOptions) -> TokenEncoder:
        return TokenEncoder([], [], shape.d_model, shape.order, options.seed)

    assert ModelSpec.model_validate({**BASE, "encoder": "toy"}).encoder == "toy"
    assert "toy" in ModelSpec.model_json_schema()["properties"]["encoder"]["enum"]
    with pytest.raises(ValidationError, match=r"encoder must be one of \[.*'toy'\], got 'lstm'"):
        ModelSpec.model_validate({**BASE, "encoder": "lstm"})
    with pytest.raises(ValidationError, match=r"node_state must be one of \['features', 'mask', 'pairs'\], got 'x'"):
        ModelSpec.model_validate({**BASE, "extractor_kwargs": {"node_state": "x"}})


TRAINING = {
    "action_type": "continuous",
    "group_size": 4,
    "n_envs": 8,
    "n_timesteps": 1000,
    "learning_rate": 1e-3,
    "n_epochs": 2,
    "gamma": 0.7,
    "clip_range": 0.2,
    "kl_coef": 0.0,
    "n_steps": 10,
}


def test_the_training_spec_takes_tgrpos_own_options_and_names_a_bad_one() -> None:
    spec = TrainingSpec(**TRAINING, process="reward_to_go", loss_aggregation="token", max_grad_norm=1.0)
    assert spec.batch_size is None and spec.process == "reward_to_go" and spec.distinct_first_actions is None
    for key, value, message in [
        ("process", "rewards", r"process must be one of \[False, True, 'reward_to_go'\], got 'rewards'"),
        ("loss_aggregation", "mean", r"loss_aggregation must be one of \['trajectory', 'token'\], got 'mean'"),
        ("distinct_first_actions", True, "distinct_first_actions needs a discrete action type"),
        ("max_grad_norm", 0.0, "max_grad_norm"),
    ]:
        with pytest.raises(ValidationError, match=message):
            TrainingSpec(**TRAINING, **{key: value})
