"""Gymnasium environments for ARMAIT's two case studies, registered on import under the ``armait/`` namespace.

- ``armait/UavDataCollection-v0``: discrete multi-UAV routing for WPT-assisted IoT data collection (paper Sec. V).
- ``armait/UavMec-v0``: continuous multi-UAV trajectory control for mobile edge computing (paper Sec. IV).
- ``armait/UavDataCollection500-v0``: the data-collection env at the paper's scale (N = 500) as its own id, because
  rl-zoo keys hyperparameters by env id.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

ENV_IDS = {
    "armait/UavDataCollection-v0": "armait_envs.data_collection:UavDataCollectionEnv",
    "armait/UavMec-v0": "armait_envs.mec:UavMecEnv",
}

#: Extra ids: (canonical id, default kwargs).
ENV_ALIASES = {
    "armait/UavDataCollection500-v0": ("armait/UavDataCollection-v0", {"n_devices": 500, "max_devices": 500}),
}

for _env_id, _entry_point in ENV_IDS.items():
    if _env_id not in registry:
        register(id=_env_id, entry_point=_entry_point)
for _alias, (_env_id, _kwargs) in ENV_ALIASES.items():
    if _alias not in registry:
        register(id=_alias, entry_point=ENV_IDS[_env_id], kwargs=dict(_kwargs))
