"""OpenAI-compatible chat endpoints (DeepSeek, vLLM, llama.cpp ``llama-server``, Ollama's ``/v1``) with a fallback
to the offline planner.

:class:`GuardedChatGenerator` wraps Haystack's ``OpenAIChatGenerator`` and refuses any reply the agent cannot use:
a transport error, a tool call to an unknown tool, tool-call arguments that were not valid JSON (Haystack drops
those calls), or a reply with neither a tool call nor a JSON spec. A refusal raises, so Haystack's
``FallbackChatGenerator`` hands that step to the offline planner; after the first refusal the endpoint is not tried
again in the same run. A text-only reply that holds a JSON object is turned into a ``submit_spec`` call (for servers
without tool calling): what an LLM returns is data, validated by ``submit_spec``, never executed.

Each request has a deadline, :attr:`LLMConfig.timeout_s` (``--llm-timeout``), for the request as a whole: the HTTP
client's own timeout bounds each read, so a server that sends a byte every few seconds would hold it forever. A
request past its deadline is a refusal like any other; every refusal is recorded in the trace and said on stderr.
"""

from __future__ import annotations

import json
import math
import os
import sys
import threading
from dataclasses import dataclass
from typing import Any

from armait_rag.offline import quiet_haystack
from armait_rag.planner import OfflinePlanner
from armait_rag.redact import redact_text, redact_url, register_secret
from armait_rag.session import Session

quiet_haystack()  # before Haystack's first import, which reads the telemetry switch

from haystack import component  # noqa: E402
from haystack.components.generators.chat import FallbackChatGenerator, OpenAIChatGenerator  # noqa: E402
from haystack.dataclasses import ChatMessage, ToolCall  # noqa: E402
from haystack.utils import Secret  # noqa: E402

ENV_URL, ENV_MODEL, ENV_API_KEY = "ARMAIT_LLM_URL", "ARMAIT_LLM_MODEL", "ARMAIT_LLM_API_KEY"
#: The token sent when no key is set (local servers accept any): no secret, so it is not masked.
DEFAULT_API_KEY = "sk-local"


class LLMReplyError(RuntimeError):
    """The endpoint failed or answered something the agent cannot use."""


class LLMDeadlineError(LLMReplyError):
    """The endpoint's reply was not complete within the request's deadline (:attr:`LLMConfig.timeout_s`)."""


@dataclass(frozen=True)
class LLMConfig:
    """Where the OpenAI-compatible endpoint is.

    :param url: base URL including ``/v1``, e.g. ``http://127.0.0.1:8000/v1``.
    :param model: the model name the server expects.
    :param api_key: the key (local servers accept any non-empty token).
    :param timeout_s: the deadline of each request as a whole, from sending it to the last byte of the reply, however
        the bytes trickle in; there are no retries, so a dead or slow endpoint falls back within it.
    :param seed: sampling seed sent with temperature 0, for servers that honour it.
    """

    url: str
    model: str
    api_key: str = DEFAULT_API_KEY
    timeout_s: float = 60.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.url.startswith(("http://", "https://")):
            raise ValueError(f"llm url must start with http:// or https://, got {redact_url(self.url)!r}")
        if not self.model:
            raise ValueError("llm model must be a non-empty name")
        if not (self.timeout_s > 0 and math.isfinite(self.timeout_s)):
            raise ValueError(f"llm timeout_s must be a finite number of seconds > 0, got {self.timeout_s!r}")
        if self.api_key != DEFAULT_API_KEY:
            # An endpoint may quote the key back (a 401's "Incorrect API key provided: ..."): masked from then on in
            # every message, the console, trace.json and the report (armait_rag.redact.redact_text).
            register_secret(self.api_key)

    @classmethod
    def from_env(cls, url: str | None = None, model: str | None = None, **kwargs: Any) -> LLMConfig | None:
        """Arguments first, then ``ARMAIT_LLM_URL``/``ARMAIT_LLM_MODEL``/``ARMAIT_LLM_API_KEY``; ``None`` if no URL."""
        url = url or os.environ.get(ENV_URL)
        if not url:
            return None
        model = model or os.environ.get(ENV_MODEL)
        if not model:
            raise ValueError(f"an LLM url needs a model name (--llm-model or {ENV_MODEL})")
        api_key = os.environ.get(ENV_API_KEY) or DEFAULT_API_KEY
        return cls(url=url, model=model, api_key=api_key, **kwargs)


def _json_object(text: str) -> dict[str, Any] | None:
    start = text.find("{")
    if start < 0:
        return None
    try:
        value, _ = json.JSONDecoder().raw_decode(text[start:])
    except json.JSONDecodeError:
        return None
    return value if isinstance(value, dict) else None


def usable_reply(reply: ChatMessage, tool_names: set[str]) -> ChatMessage:
    """The reply if the agent can act on it (a JSON-only text becomes a ``submit_spec`` call).

    :raises LLMReplyError: saying what is wrong with the reply.
    """
    if reply.tool_calls:
        unknown = sorted({call.tool_name for call in reply.tool_calls} - tool_names)
        if unknown:
            raise LLMReplyError(f"reply calls unknown tool(s) {unknown}; known: {sorted(tool_names)}")
        return reply
    if reply.meta.get("finish_reason") == "tool_calls":
        raise LLMReplyError("reply announced tool calls but their arguments were not valid JSON")
    payload = _json_object(reply.text or "")
    if payload is None:
        raise LLMReplyError(f"reply has neither a tool call nor a JSON spec: {(reply.text or '')[:200]!r}")
    arguments = payload if set(payload) == {"spec"} else {"spec": payload}
    call = ToolCall(tool_name="submit_spec", arguments=arguments, id="json-text-spec")
    return ChatMessage.from_assistant(text=None, tool_calls=[call], meta=reply.meta)


@component
class GuardedChatGenerator:
    """An ``OpenAIChatGenerator`` whose unusable replies raise (see the module docstring).

    :param config: the endpoint.
    :param session: the run's state; each step and each failure is recorded in its trace.
    """

    def __init__(self, config: LLMConfig, session: Session) -> None:
        self.config = config
        self.session = session
        self.failure: str | None = None
        self.generator = OpenAIChatGenerator(
            api_key=Secret.from_token(config.api_key),
            model=config.model,
            api_base_url=config.url,
            timeout=config.timeout_s,
            max_retries=0,
            generation_kwargs={"temperature": 0.0, "seed": config.seed},
        )

    def _fail(self, reason: str) -> LLMReplyError:
        reason = redact_text(reason)  # a reply or an error may quote the key or a password back
        self.failure = reason
        fallback = "the offline planner"
        self.session.record("llm_failure", generator=f"llm:{self.config.model}", error=reason, fallback=fallback)
        # said when it happens: the user waiting on the endpoint learns why the plan is not the LLM's
        print(f"armait: LLM {self.config.model!r} failed: {reason}; {fallback} takes over", file=sys.stderr)
        return LLMReplyError(reason)

    def _request(self, messages: list[ChatMessage], tools: Any) -> dict[str, Any]:
        """The endpoint's reply, within the deadline.

        The request runs in a worker thread that is waited for at most ``timeout_s``: a client-side read timeout
        alone restarts with every byte that arrives. A worker still running then is left to end by itself (its
        reads time out once the server stops sending; a daemon thread never holds up the process's exit) and its
        reply is dropped: the endpoint is not used again in this run.

        :param messages: the chat so far.
        :param tools: the agent's tools.
        :raises LLMDeadlineError: when the reply is not complete within ``timeout_s``.
        """
        outcome: dict[str, Any] = {}

        def request() -> None:
            try:
                outcome["reply"] = self.generator.run(messages=messages, tools=tools)
            except BaseException as error:  # noqa: BLE001 - handed over to the waiting thread
                outcome["error"] = error

        worker = threading.Thread(target=request, name=f"llm-request-{self.config.model}", daemon=True)
        worker.start()
        worker.join(self.config.timeout_s)
        if worker.is_alive():
            raise LLMDeadlineError(
                f"no complete reply within {self.config.timeout_s:g} s (the --llm-timeout deadline of a request)"
            )
        if "error" in outcome:
            raise outcome["error"]
        return outcome["reply"]

    @component.output_types(replies=list[ChatMessage])
    def run(
        self,
        messages: list[ChatMessage],
        streaming_callback: Any = None,
        generation_kwargs: dict[str, Any] | None = None,
        *,
        tools: Any = None,
        tools_strict: bool | None = None,
    ) -> dict[str, list[ChatMessage]]:
        if self.session.budget_spent():
            # Stop without asking the endpoint: a reply with no tool call ends the Haystack agent.
            text = f"Stopping: the round budget of {self.session.max_rounds} is spent."
            self.session.record("generate", generator=f"llm:{self.config.model}", text=text)
            meta = {"model": self.config.model, "finish_reason": "stop"}
            return {"replies": [ChatMessage.from_assistant(text=text, meta=meta)]}
        if self.failure is not None:
            raise LLMReplyError(f"endpoint disabled for this run after: {self.failure}")
        try:
            replies = self._request(messages, tools)["replies"]
        except LLMDeadlineError as error:
            raise self._fail(str(error)) from error
        except Exception as error:  # noqa: BLE001 - any transport or server error means: fall back
            # Transport errors may quote the endpoint URL, password included, and a 401 the API key itself; the
            # reason goes into trace.json redacted. Not chained: a traceback would print the original text.
            raise self._fail(f"{type(error).__name__}: {error}") from None
        if not replies:
            raise self._fail("the endpoint returned no choices")
        try:
            reply = usable_reply(replies[0], {tool.name for tool in tools or []})
        except LLMReplyError as error:  # quotes the reply, which may echo a secret: not chained
            raise self._fail(str(error)) from None
        self.session.record(
            "generate", generator=f"llm:{self.config.model}", tools=[call.tool_name for call in reply.tool_calls]
        )
        return {"replies": [reply]}


def build_chat_generator(session: Session, config: LLMConfig | None) -> Any:
    """The offline planner alone, or the guarded endpoint with the offline planner as fallback."""
    offline = OfflinePlanner(session)
    if config is None:
        return offline
    return FallbackChatGenerator(chat_generators=[GuardedChatGenerator(config, session), offline])
