"""``armait plan "<mission>" -o DIR``: write ``spec.yaml``, ``hyperparams.yml`` and ``trace.json``; ``armait
ingest``: (re)build the knowledge base the planner retrieves from.

Exit status: 0 on success; 2 on bad input (an empty, garbage or overlong mission, a value out of range, missing
critical parameters under ``--non-interactive``, an output folder that would be overwritten without ``--force``);
the refusal of missing parameters gives the words that state each in the mission, the ``--set`` options, and
``--paper-defaults``, which takes the paper's value for each one the mission does not state and records it;
1 when planning itself fails (no spec passed verification, the Qdrant folder is locked by another process). The
three files are written into a temporary folder next to DIR and moved into place only when all three are complete.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import shutil
import sys
import tempfile
import urllib.parse
from pathlib import Path
from typing import Any

import yaml

from armait.locks import add_wait_argument, folder_lock
from armait.outputs import check_output_folder, check_output_target, current_umask, refuse_foreign, write_manifest
from armait.zoo.hyperparams import check_literal
from armait_rag.mission import MissionError, to_number, validate_mission
from armait_rag.redact import redact_text, redact_url
from armait_rag.session import Question
from armait_rag.spec import check_counts, hyperparams

OUTPUT_FILES = ("spec.yaml", "hyperparams.yml", "trace.json")
MAX_ATTEMPTS = 3


def parse_sets(items: list[str]) -> dict[str, Any]:
    """``--set NAME=VALUE`` items as a mapping, each count checked against its bound
    (:data:`armait_rag.spec.COUNT_BOUNDS`).

    :raises ValueError: naming the item on a malformed one, a non-number, or a count above its bound.
    """
    values: dict[str, Any] = {}
    for item in items:
        name, sep, raw = item.partition("=")
        if not sep or not name.strip() or not raw.strip():
            raise ValueError(f"--set expects NAME=VALUE, got {item!r}")
        name = name.strip()
        if name in ("scenario", "objective"):
            values[name] = raw.strip().lower().replace(" ", "_")
            continue
        try:
            values[name] = to_number(raw)
        except ValueError:
            raise ValueError(f"--set {name} must be a number, got {raw!r}") from None
        if name in values and not math.isfinite(values[name]):
            raise ValueError(f"--set {name} must be finite, got {raw!r}")
    check_counts(values, where="--set ")
    return values


def check_qdrant_url(url: str) -> None:
    """Refuse a ``--qdrant-url`` that is not ``http(s)://host[:port][/path]``, before anything is loaded.

    :raises ValueError: naming the URL and what is wrong with it.
    """
    try:
        parts = urllib.parse.urlsplit(url)
        port = parts.port
    except ValueError as error:
        raise ValueError(f"--qdrant-url {redact_url(url)!r} is not a valid URL: {error}") from None
    if parts.scheme not in ("http", "https"):
        raise ValueError(f"--qdrant-url must start with http:// or https://, got {redact_url(url)!r}")
    if not parts.hostname:
        raise ValueError(f"--qdrant-url {redact_url(url)!r} has no host name")
    if port == 0:
        raise ValueError(f"--qdrant-url {redact_url(url)!r} has port 0")


def check_qdrant_path(path: str | os.PathLike | None) -> None:
    """Refuse a ``--qdrant-path`` that exists and is not a folder, before the embedding model is loaded.

    :param path: the ``--qdrant-path`` value, or ``None`` for the default folder.
    :raises ValueError: naming the path.
    """
    if path is not None and Path(path).exists() and not Path(path).is_dir():
        raise ValueError(f"--qdrant-path {str(path)!r} exists and is not a folder")
    if path is not None:  # the knowledge base writes its store there: never into the installed package
        check_output_target(path, "--qdrant-path")


def prompt_user(questions: list[Question]) -> dict[str, str]:
    """Ask each question on the terminal until the answer parses (at most three tries each).

    :raises MissingParameters: when input ends, with every question (a new run has to answer them all).
    :raises MissionError: when a question gets no valid answer.
    """
    answers = {}
    print("The mission needs more information (Algorithm 1, task clarification):", file=sys.stderr)
    for question in questions:
        for _ in range(MAX_ATTEMPTS):
            try:
                raw = input(f"{question.name} - {question.prompt}\n> ")
            except EOFError:
                # here, not above: armait_rag.agent loads the LLM client and the knowledge base (seconds), and armait
                # --help imports this module
                from armait_rag.agent import MissingParameters

                raise MissingParameters(questions, reason=f"input ended before {question.name} was answered") from None
            try:
                question.parse(raw)
            except ValueError as error:
                print(f"  invalid: {error}", file=sys.stderr)
                continue
            answers[question.name] = raw
            break
        else:
            raise MissionError(f"no valid value for {question.name} after {MAX_ATTEMPTS} tries")
    return answers


def missing_message(questions: list[Question], why: str) -> str:
    """The refusal of parameters nobody could be asked for, with each way forward: the words that state the missing
    ones in the mission, the ``--set`` options, and ``--paper-defaults`` for those the paper gives a value.

    :param questions: the unanswered questions (:attr:`armait_rag.agent.MissingParameters.questions`).
    :param why: why nobody answered them, e.g. ``"--non-interactive"``.
    :return: the message, one line per question and per way forward.
    """
    missing = [question for question in questions if question.default is not None]
    unclear = [question.name for question in questions if question.default is None]
    head = [f"missing critical parameter(s) {[question.name for question in missing]}"] if missing else []
    head += [f"unclear or not stated: {unclear}"] if unclear else []
    lines = [f"{'; '.join(head)} ({why}):", *(f"  {question.name}: {question.prompt}" for question in questions)]
    words = list(dict.fromkeys(question.words for question in questions if question.words))
    if words:
        lines.append("add to the mission: " + ", ".join(f'"{text}"' for text in words))
    sets = " ".join(f"--set {question.name}=VALUE" for question in questions)
    lines.append(f"{'or ' if words else ''}supply them with {sets}")
    if missing:
        values = ", ".join(f"{question.name}={question.default:g}" for question in missing)
        which = "" if not unclear else " for the missing ones"
        lines.append(f"or pass --paper-defaults to take the paper's values{which} ({values})")
    return "\n".join(lines)


def plan_with_kb(
    mission: str,
    *,
    qdrant_path: str | os.PathLike | None = None,
    qdrant_url: str | None = None,
    collection: str | None = None,
    **planning: Any,
) -> Any:
    """Plan ``mission`` over the knowledge base, ingested first so that it is current: the planning step of
    ``armait plan`` and, given more than the mission, of ``armait run``.

    :param mission: the mission text.
    :param qdrant_path: the local Qdrant folder (default: the user cache dir).
    :param qdrant_url: a Qdrant server instead of local mode.
    :param collection: the collection name (default: the knowledge base's).
    :param planning: :func:`armait_rag.agent.plan_mission`'s keyword arguments (``overrides``, ``ask``, ``llm``,
        ``max_rounds``, ``paper_defaults``).
    :return: the :class:`armait_rag.agent.PlanResult`.
    """
    # here, not above: the agent and the knowledge base take seconds, and armait --help imports this module
    from armait_rag.agent import plan_mission
    from armait_rag.knowledge_base import KnowledgeBase

    store = {"collection": collection} if collection else {}
    with KnowledgeBase(path=qdrant_path, url=qdrant_url, **store) as kb:
        kb.ingest()
        return plan_mission(mission, kb, **planning)


def _check_output(output: str, force: bool) -> Path:
    """Refuse an output folder the plan could not be written to, or would overwrite without ``force``, before
    planning starts (:func:`armait.outputs.check_output_folder`). Even with ``force``, a plan file that no armait
    command wrote (its folder's manifest does not list it) is refused, never overwritten.

    :param output: the ``-o/--output`` value.
    :param force: whether existing plan files may be overwritten.
    :return: the folder.
    :raises ValueError: naming the folder and what is wrong.
    """
    folder = check_output_folder(output, "-o/--output")
    clashes = [name for name in OUTPUT_FILES if os.path.lexists(folder / name)]
    if clashes and not force:
        raise ValueError(f"output folder {str(folder)!r} already holds {clashes}; pass --force to overwrite")
    if clashes:
        refuse_foreign(folder, "-o/--output", only=clashes)
    return folder


def write_outputs(folder: Path, texts: dict[str, str]) -> None:
    """Write every file into a temporary sibling folder, then move them into ``folder`` (each move is atomic)."""
    folder = folder.resolve()
    folder.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent))
    # mkdtemp makes the folder 0700; the plan folder gets the mode any folder the user makes would get.
    staging.chmod(0o777 & ~current_umask())
    try:
        for name, text in texts.items():
            (staging / name).write_text(text, encoding="utf-8")
        write_manifest(staging, "plan", texts)
        if not folder.exists():
            os.rename(staging, folder)
            return
        for name in texts:
            os.replace(staging / name, folder / name)
        write_manifest(folder, "plan", texts)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def render_outputs(result: Any) -> dict[str, str]:
    """The three files' text; the hyperparameter file is checked to hold literals and to round-trip through YAML."""
    config = hyperparams(result.spec)
    check_literal(config, where="hyperparams.yml")
    text = yaml.safe_dump(config, sort_keys=False, default_flow_style=False)
    if yaml.safe_load(text) != config:
        raise RuntimeError("hyperparams.yml does not read back as written")
    spec_text = yaml.safe_dump(result.spec.model_dump(mode="json"), sort_keys=False, allow_unicode=True)
    return {"spec.yaml": spec_text, "hyperparams.yml": text, "trace.json": json.dumps(result.trace, indent=2) + "\n"}


def mission_notes(trace: dict[str, Any]) -> list[str]:
    """What the mission reader read differently from the words (a thousands separator, a non-square area) or did not
    use (a percentage, a value no parameter takes): the commands print these, so nothing is dropped unseen.

    :param trace: a plan's trace (``trace.json``).
    :return: the notes, in the order they were made.
    """
    return list(trace.get("structured_query", {}).get("notes", []))


def _fail(code: int, message: str, command: str = "plan") -> int:
    # errors of the Qdrant client or an LLM endpoint may quote its URL, password included
    print(f"armait {command}: error: {redact_text(message)}", file=sys.stderr)
    return code


def _check_store(qdrant_url: str | None, collection: str | None) -> None:
    """Refuse a bad ``--qdrant-url`` or ``--collection`` before anything is loaded.

    :param qdrant_url: the ``--qdrant-url`` value, or ``None`` for local mode.
    :param collection: the ``--collection`` value.
    :raises ValueError: naming the option and its value.
    """
    if qdrant_url is not None:
        check_qdrant_url(qdrant_url)
    if not re.fullmatch(r"[A-Za-z0-9_-]+", collection or ""):
        raise ValueError(f"--collection must be letters, digits, '_' or '-', got {collection!r}")


def read_stdin() -> str:
    """The mission on stdin, its bytes that are not UTF-8 kept as Python keeps them in ``argv`` (lone surrogates), so
    that :func:`armait_rag.mission.validate_mission` refuses both the same way, naming the byte (a strict decode raised
    its own error in a UTF-8 locale; another locale's stdin let them through to the planner)."""
    stream = getattr(sys.stdin, "buffer", None)
    if stream is None:  # a replaced stdin (a StringIO) holds text already
        return sys.stdin.read()
    return stream.read().decode("utf-8", "surrogateescape")


def run_plan(args: argparse.Namespace) -> int:
    """Handler of ``armait plan``; returns the exit status.

    The output folder's lock (:mod:`armait.locks`) is held from the check of its files to the plan's write, so a
    second plan into the folder is refused (or waits, ``--wait-lock``) instead of overwriting the first unasked.
    """
    with contextlib.ExitStack() as held:
        return _plan(args, held)


def _plan(args: argparse.Namespace, held: contextlib.ExitStack) -> int:
    """:func:`run_plan`, the output folder's lock entered into ``held``."""
    mission = read_stdin() if args.mission == "-" else args.mission
    try:
        validate_mission(mission)
        if not 1 <= args.max_rounds <= 10:
            raise ValueError(f"--max-rounds must be in [1, 10], got {args.max_rounds}")
        if not (args.llm_timeout > 0 and math.isfinite(args.llm_timeout)):
            raise ValueError(f"--llm-timeout must be a finite number of seconds > 0, got {args.llm_timeout}")
        overrides = parse_sets(args.set or [])
        _check_store(args.qdrant_url, args.collection)
        check_qdrant_path(args.qdrant_path)
        option = "-o/--output"
        wait = getattr(args, "wait_lock", False)
        held.enter_context(folder_lock(check_output_folder(args.output, option), option, wait=wait))
        output = _check_output(args.output, args.force)
        # here, not above: the LLM client, the agent and the knowledge base take seconds, and armait --help imports
        # this module
        from armait_rag.llm import LLMConfig

        llm = LLMConfig.from_env(args.llm_url, args.llm_model, timeout_s=args.llm_timeout, seed=args.seed)
    except ValueError as error:
        return _fail(2, str(error))
    from armait_rag.agent import MissingParameters, PlanningError
    from armait_rag.knowledge_base import KnowledgeBaseBusy

    try:
        result = plan_with_kb(
            mission,
            qdrant_path=args.qdrant_path,
            qdrant_url=args.qdrant_url,
            collection=args.collection,
            overrides=overrides,
            llm=llm,
            max_rounds=args.max_rounds,
            ask=None if args.non_interactive else prompt_user,
            paper_defaults=args.paper_defaults,
        )
    except MissingParameters as error:
        return _fail(2, missing_message(error.questions, error.reason or "--non-interactive"))
    except MissionError as error:
        return _fail(2, str(error))
    except PlanningError as error:
        return _fail(1, str(error))
    except KnowledgeBaseBusy as error:  # the message names the holder and the options around it
        return _fail(1, str(error))
    except RuntimeError as error:
        if _is_qdrant_error(error) and args.qdrant_url:
            return _fail(1, f"cannot use the Qdrant server at {redact_url(args.qdrant_url)}: {error}")
        # Qdrant local mode: another process holds the folder's lock.
        return _fail(1, f"{error} (close the other armait process, or use --qdrant-url with a Qdrant server)")
    except Exception as error:
        if not (_is_qdrant_error(error) or isinstance(error, OSError)):
            raise
        where = f"the Qdrant server at {redact_url(args.qdrant_url)}" if args.qdrant_url else "the knowledge base"
        return _fail(1, f"cannot use {where}: {type(error).__name__}: {error}")
    try:
        write_outputs(output, render_outputs(result))
    except OSError as error:
        return _fail(1, f"cannot write the plan to {str(output)!r}: {error}")
    spec = result.spec
    print(
        f"{spec.env_id}: {spec.model.n_layers} layers at {spec.model.attention_ratio} attention, "
        f"{spec.model.head} head, T-GRPO G={spec.training.group_size}; "
        f"{result.trace['rounds']} round(s); wrote {', '.join(OUTPUT_FILES)} to {output}"
    )
    for note in mission_notes(result.trace):
        print(f"note: {note}")
    return 0


def run_ingest(args: argparse.Namespace) -> int:
    """Handler of ``armait ingest``; returns the exit status (2: a bad option, 1: the store cannot be used)."""
    try:
        _check_store(args.qdrant_url, args.collection)
        check_qdrant_path(args.qdrant_path)
    except ValueError as error:
        return _fail(2, str(error), command="ingest")
    # here, not above: the knowledge base takes seconds, and armait --help imports this module
    from armait_rag.knowledge_base import KnowledgeBase, KnowledgeBaseBusy

    try:
        with KnowledgeBase(path=args.qdrant_path, url=args.qdrant_url, collection=args.collection) as kb:
            report = kb.ingest()
    except KnowledgeBaseBusy as error:  # the message names the holder and the options around it
        return _fail(1, str(error), command="ingest")
    except Exception as error:
        if not (_is_qdrant_error(error) or isinstance(error, (OSError, RuntimeError))):
            raise
        where = f"the Qdrant server at {redact_url(args.qdrant_url)}" if args.qdrant_url else "the knowledge base"
        return _fail(1, f"cannot use {where}: {type(error).__name__}: {error}", command="ingest")
    print(f"wrote {len(report.written)}, unchanged {report.unchanged}, deleted {len(report.deleted)}")
    return 0


def _is_qdrant_error(error: BaseException) -> bool:
    """Whether ``error`` comes from the Qdrant client or the connection under it (a server that is down, a name that
    does not resolve, a server that answers something else)."""
    module = type(error).__module__ or ""
    return module.startswith(("qdrant_client", "httpx", "httpcore", "grpc")) or isinstance(error, ConnectionError)


def add_paper_defaults_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--paper-defaults`` (``armait plan`` and ``armait run``).

    :param parser: the subcommand's parser.
    """
    parser.add_argument(
        "--paper-defaults",
        action="store_true",
        help="give each critical parameter the mission does not state the paper's value instead of asking for it; "
        "spec.yaml (paper_defaults), trace.json and a note list the values taken",
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``plan`` and ``ingest`` subcommands to an ``argparse`` subparsers object.

    :param subparsers: the object ``ArgumentParser.add_subparsers()`` returned.
    """
    ingest = subparsers.add_parser(
        "ingest", help="(re)build the planner's knowledge base; only changed documents are embedded"
    )
    ingest.add_argument("--qdrant-path", default=None, help="local Qdrant folder (default: the user cache dir)")
    ingest.add_argument("--qdrant-url", default=None, help="a Qdrant server instead of local mode")
    ingest.add_argument("--collection", default="armait_knowledge", help="Qdrant collection name")
    ingest.set_defaults(handler=run_ingest)
    parser = subparsers.add_parser(
        "plan",
        help="turn a plain-language UAV mission into a spec and rl-zoo YAML",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("mission", help="the mission text ('-' reads it from stdin)")
    parser.add_argument("-o", "--output", required=True, help="folder for spec.yaml, hyperparams.yml, trace.json")
    parser.add_argument("--non-interactive", action="store_true", help="never prompt: exit 2 listing what is missing")
    parser.add_argument(
        "--set",
        action="append",
        metavar="NAME=VALUE",
        help="an env parameter (or scenario/objective) not stated in the mission; repeatable",
    )
    add_paper_defaults_argument(parser)
    parser.add_argument(
        "--force",
        action="store_true",
        help="overwrite the plan files of an earlier armait plan (never files it did not write)",
    )
    add_wait_argument(parser)
    parser.add_argument("--qdrant-path", default=None, help="local Qdrant folder (default: the user cache dir)")
    parser.add_argument("--qdrant-url", default=None, help="a Qdrant server instead of local mode")
    parser.add_argument("--collection", default="armait_knowledge", help="Qdrant collection name")
    parser.add_argument("--llm-url", default=None, help="OpenAI-compatible base URL (or ARMAIT_LLM_URL)")
    parser.add_argument("--llm-model", default=None, help="model name at that endpoint (or ARMAIT_LLM_MODEL)")
    parser.add_argument(
        "--llm-timeout",
        type=float,
        default=60.0,
        help="deadline in seconds of each LLM request as a whole, from sending it to the reply's last byte; past it "
        "the offline planner takes over (default: 60)",
    )
    parser.add_argument("--max-rounds", type=int, default=3, help="rounds of rewrite, retrieve, generate, verify")
    parser.add_argument(
        "--seed", type=int, default=0, help="sampling seed sent to the LLM (the planner is deterministic)"
    )
    parser.set_defaults(handler=run_plan)
