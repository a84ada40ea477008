"""T-GRPO (Trajectory-Group Relative Policy Optimization) as a Stable-Baselines3 algorithm."""

from sb3_tgrpo.buffers import GroupRolloutBuffer
from sb3_tgrpo.policies import CnnPolicy, MlpPolicy, MultiInputPolicy
from sb3_tgrpo.tgrpo import TGRPO

__all__ = ["TGRPO", "GroupRolloutBuffer", "CnnPolicy", "MlpPolicy", "MultiInputPolicy"]
