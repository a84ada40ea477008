"""The environment switches rag needs, set where they are needed rather than when ``armait_rag`` is imported.

- Haystack reads ``HAYSTACK_TELEMETRY_ENABLED`` once, when it is first imported, and with telemetry on it writes a
  user id under ``~/.haystack`` and posts events. Each rag module that imports Haystack therefore calls
  :func:`quiet_haystack` just before its Haystack imports; importing ``armait_rag`` itself, or a module without Haystack
  (:mod:`armait_rag.mission`, :mod:`armait_rag.spec`), changes nothing.
- The Hugging Face libraries read ``HF_HUB_OFFLINE``/``TRANSFORMERS_OFFLINE`` when they load; :func:`offline_hub`
  sets them only while the embedding model is imported and loaded, then restores the process environment, so
  subprocesses and other Hugging Face users of the process see what the user set.

This module imports nothing but the standard library.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

TELEMETRY_VARIABLE = "HAYSTACK_TELEMETRY_ENABLED"
#: The variables that keep the Hugging Face hub and transformers from reaching the network.
OFFLINE_VARIABLES = ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE")


def quiet_haystack() -> None:
    """Switch Haystack's telemetry off before Haystack is first imported, unless the user set the variable."""
    os.environ.setdefault(TELEMETRY_VARIABLE, "False")


@contextmanager
def offline_hub() -> Iterator[None]:
    """Hugging Face offline mode for the duration of the block (an explicit setting of the user's wins).

    The embedding model is a local path loaded with ``local_files_only``, so this is a second guard: a library that
    would still try the hub fails fast instead of waiting on the network.
    """
    saved = {name: os.environ.get(name) for name in OFFLINE_VARIABLES}
    for name in OFFLINE_VARIABLES:
        os.environ.setdefault(name, "1")
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
