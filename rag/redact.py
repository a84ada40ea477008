"""Passwords out of every URL armait writes or prints: reports, study attributes, run folders, logs and traces.

A URL's password (``postgresql://user:***@host/db``) and query parameters that carry a secret (``?password=``,
``?token=``, ``?api_key=`` ...) are replaced by ``***``; everything else (user, host, port, database) stays, so a
report still says where the study lives. URLs are split by SQLAlchemy's own parser (``make_url``, the one
``RDBStorage`` connects with) when SQLAlchemy is installed and by :mod:`urllib.parse` otherwise and for
``http(s)://`` URLs. Where the two could disagree (several ``@`` before the path) the whole user info after the user
name is hidden rather than guessed at.

A secret handed to the process itself (an LLM endpoint's API key) is registered with :func:`register_secret` and
masked by :func:`redact_text` wherever it appears, as an endpoint's error that quotes it back would otherwise put it
on the console and in ``trace.json``.

Importing this module is cheap (standard library only; SQLAlchemy is imported on first use).
"""

from __future__ import annotations

import json
import re
import sys
from collections.abc import Sequence
from importlib.util import find_spec
from typing import Any
from urllib.parse import parse_qsl, quote, urlencode, urlsplit, urlunsplit

MASK = "***"
#: query parameters whose values are hidden (compared in lower case): libpq's ``password``/``sslpassword``, and the
#: usual token names of HTTP APIs
SECRET_QUERY_KEYS = frozenset(
    {"password", "passwd", "pwd", "sslpassword", "secret", "token", "access_token", "api_key", "apikey", "key"}
)
_SCHEME = re.compile(r"[A-Za-z][A-Za-z0-9+.\-]*://")
# only locates URL candidates in free text; each one is then split by a real parser (redact_url)
_URL_IN_TEXT = re.compile(r"[A-Za-z][A-Za-z0-9+.\-]*://[^\s'\"`<>]+")
_HTTP_SCHEMES = ("http", "https", "ws", "wss")
#: a secret of a libpq key=value connection string (``host=db password=s3cret``, or ``password='a b'``): libpq's
#: password keywords only, so that ``key=3`` or ``token=`` in ordinary text stays as it is
_DSN_SECRET = re.compile(r"(?i)\b((?:ssl)?password|passwd|pwd)(\s*=\s*)('(?:[^'\\]|\\.)*'|[^\s'\"]+)")


def redact_url(url: str) -> str:
    """``url`` with its password and secret query values replaced by ``***``.

    :param url: any string; one without ``scheme://`` (a journal path, a host name) comes back unchanged, but for
        the passwords of a libpq key=value connection string (``host=db password=***``).
    :return: the URL with no secret in it.
    """
    match = _SCHEME.match(url)
    if match is None:
        return redact_dsn(url)
    scheme = match.group()[:-3].lower()
    authority_and_path = url[match.end() :].split("?", 1)[0].split("#", 1)[0]
    if authority_and_path.count("@") > 1:
        # "u:p@ss@host": parsers split this differently (SQLAlchemy at the first "@", urllib at the last)
        return _mask_query(_mask_user_info(url, match.end()))
    try:
        if scheme.split("+", 1)[0] not in _HTTP_SCHEMES and find_spec("sqlalchemy") is not None:
            redacted = _redact_with_sqlalchemy(url)
        else:
            redacted = _redact_with_urllib(url, has_at=("@" in authority_and_path))
    except ValueError:
        # an URL no parser accepts can still hold a password: hide all the user info
        redacted = _mask_user_info(url, match.end())
    return _mask_query(redacted)


def redact_dsn(text: str) -> str:
    """``text`` with the password of every libpq ``key=value`` connection string in it replaced by ``***``."""
    return _DSN_SECRET.sub(lambda match: f"{match.group(1)}{match.group(2)}{MASK}", text)


def redact_text(text: str) -> str:
    """Every URL inside ``text`` (a message, a command line) redacted with :func:`redact_url`, and every libpq
    ``password=...`` with :func:`redact_dsn`.

    URLs end at white space or a quote here; redact an argument list with :func:`redact_argv` instead, which keeps
    each argument whole.
    """
    return redact_secrets(redact_dsn(_URL_IN_TEXT.sub(lambda match: redact_url(match.group()), text)))


#: Secrets this process was handed (an LLM endpoint's API key, :func:`register_secret`): each is masked wherever
#: it appears in text armait prints or writes (an endpoint's 401 error may quote the key it was sent).
_SECRETS: set[str] = set()
#: Values shorter than this are not registered: masking a token of two or three characters everywhere would garble
#: every message, and a key that short protects nothing.
MIN_SECRET_CHARS = 4


def register_secret(value: str | None) -> None:
    """Mask ``value`` from now on in everything :func:`redact_text` and :func:`redact_secrets` see: as written, and
    as a URL query or a JSON string would quote it.

    :param value: the secret; ``None`` or one shorter than :data:`MIN_SECRET_CHARS` is ignored.
    """
    if not isinstance(value, str) or len(value) < MIN_SECRET_CHARS:
        return
    _SECRETS.update({value, quote(value, safe=""), json.dumps(value)[1:-1]})


def redact_secrets(text: str) -> str:
    """``text`` with every registered secret (:func:`register_secret`) replaced by ``***``, longest first (so a
    secret inside another is not left half-masked)."""
    for secret in sorted(_SECRETS, key=len, reverse=True):
        if secret in text:
            text = text.replace(secret, MASK)
    return text


def redact_data(value: Any) -> Any:
    """``value`` (a trace: nested dicts, lists and strings) with :func:`redact_text` applied to every string in it,
    keys included; other values are returned as they are."""
    if isinstance(value, str):
        return redact_text(value)
    if isinstance(value, dict):
        return {redact_data(key): redact_data(item) for key, item in value.items()}
    if isinstance(value, list):
        return [redact_data(item) for item in value]
    if isinstance(value, tuple):
        return tuple(redact_data(item) for item in value)
    return value


def redact_argv(argv: Sequence[str]) -> list[str]:
    """Each argument of a command line with the URL it holds (``URL``, ``--storage=URL``), or a libpq connection
    string's password, redacted.

    :param argv: the arguments (``sys.orig_argv``, ``sys.argv`` ...).
    :return: a new list; arguments without a URL are unchanged.
    """
    redacted = []
    for argument in argv:
        match = _SCHEME.search(argument)
        redacted.append(
            redact_dsn(argument) if match is None else argument[: match.start()] + redact_url(argument[match.start() :])
        )
    return redacted


def redacted_command() -> str:
    """This process's command line (``sys.orig_argv``) as one string, with passwords redacted."""
    return " ".join(redact_argv(getattr(sys, "orig_argv", sys.argv)))


def _redact_with_sqlalchemy(url: str) -> str:
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError

    try:
        parsed = make_url(url)
    except ArgumentError as error:
        raise ValueError(str(error)) from None
    if parsed.password is None:
        return url
    return parsed.render_as_string(hide_password=True)


def _redact_with_urllib(url: str, has_at: bool) -> str:
    parts = urlsplit(url)
    if parts.password is None:
        if has_at and "@" not in parts.netloc:
            # "u:p/ss@host": urllib ends the authority at the "/" inside the password
            raise ValueError(f"ambiguous user info in {parts.scheme}:// URL")
        return url
    user_info, _, host = parts.netloc.rpartition("@")
    user = user_info.partition(":")[0]
    return urlunsplit(parts._replace(netloc=f"{user}:{MASK}@{host}"))


def _mask_user_info(url: str, start: int) -> str:
    """Everything after the user name up to the last ``@`` before the path's query hidden."""
    head = url[start:].split("?", 1)[0].split("#", 1)[0]
    at = head.rfind("@")
    if at < 0:
        return url
    user, colon, _ = head[:at].partition(":")
    return url[:start] + (f"{user}:{MASK}" if colon else MASK) + url[start + at :]


def _mask_query(url: str) -> str:
    base, question, rest = url.partition("?")
    if not question:
        return url
    query, hash_mark, fragment = rest.partition("#")
    pairs = parse_qsl(query, keep_blank_values=True)
    if not any(key.lower() in SECRET_QUERY_KEYS for key, _ in pairs):
        return url
    masked = [(key, MASK if key.lower() in SECRET_QUERY_KEYS else value) for key, value in pairs]
    return f"{base}?{urlencode(masked, safe='*')}" + (f"#{fragment}" if hash_mark else "")
