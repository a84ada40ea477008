"""Suite-wide test settings."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator

os.environ.setdefault("HAYSTACK_TELEMETRY_ENABLED", "False")
os.environ.setdefault("MPLBACKEND", "Agg")
# SB3's default logger makes a fresh /tmp/SB3-<time> folder per learn() call; keep the suite's in one folder.
os.environ.setdefault("SB3_LOGDIR", tempfile.mkdtemp(prefix="armait-tests-sb3-"))

import pytest  # noqa: E402
import torch as th  # noqa: E402


@pytest.fixture(autouse=True)
def torch_single_thread() -> Iterator[None]:
    """One torch thread per test: the suite's models are tiny, and several threads on a 2-core machine only
    oversubscribe it. Restored afterwards, so a test that sets its own count (train.py's --num-threads) cannot leak."""
    previous = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(previous)


#: Per-test limit of the slow learning checks (``-m slow``); the others get pyproject's ``timeout``.
SLOW_TIMEOUT_S = 3600


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("slow") is not None and item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(SLOW_TIMEOUT_S))
