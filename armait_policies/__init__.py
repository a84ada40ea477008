"""MAIT, the Mamba-Attention Integrated Transformer policy (paper Sec. III-B), as an SB3 extension."""

from armait_policies.encoders import ENCODERS, build_encoder, layer_layout
from armait_policies.extractor import MaitExtractor
from armait_policies.policies import MaitPolicy

__all__ = ["ENCODERS", "MaitExtractor", "MaitPolicy", "build_encoder", "layer_layout"]
