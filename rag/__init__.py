"""Agentic RAG task analysis (paper Sec. III-A, Algorithm 1): a plain-language UAV mission in, a validated
:class:`armait_rag.spec.TaskSpec` and an rl-zoo hyperparameter file out.

Importing the package changes nothing in the process: the modules that import Haystack switch its telemetry off
just before (:func:`armait_rag.offline.quiet_haystack`), and the Hugging Face offline mode is set only while the
embedding model loads (:func:`armait_rag.offline.offline_hub`).
"""
