"""Agentic RAG task analysis (paper Sec. III-A, Algorithm 1): a plain-language UAV mission in, a validated
:class:`rag.spec.TaskSpec` and an rl-zoo hyperparameter file out.

Importing the package switches Haystack's telemetry off and makes the Hugging Face libraries offline-only, before
any Haystack or transformers module is imported (both read these variables once, at import).
"""

import os

os.environ.setdefault("HAYSTACK_TELEMETRY_ENABLED", "False")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
