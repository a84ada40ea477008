"""Gymnasium environments for ARMAIT's two case studies, registered on import under the ``armait/`` namespace.

- ``armait/UavDataCollection-v0``: discrete multi-UAV routing for WPT-assisted IoT data collection (paper Sec. V).
- ``armait/UavMec-v0``: continuous multi-UAV trajectory control for mobile edge computing (paper Sec. IV).
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

ENV_IDS = {
    "armait/UavDataCollection-v0": "envs.data_collection:UavDataCollectionEnv",
    "armait/UavMec-v0": "envs.mec:UavMecEnv",
}

for _env_id, _entry_point in ENV_IDS.items():
    if _env_id not in registry:
        register(id=_env_id, entry_point=_entry_point)
