"""Passwords never leave a URL: the redaction helper, ``train.py``'s view of ``--storage``, the storage and LLM
error messages, and ``$ARMAIT_STORAGE`` (the end-to-end runs against PostgreSQL are in tests/test_zoo_tune.py)."""

from __future__ import annotations

import sys

import pytest

from armait_rag.redact import redact_argv, redact_text, redact_url, redacted_command

PASSWORD = "s3cret"


@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("postgresql://postgres:s3cret@127.0.0.1:5432/test", "postgresql://postgres:***@127.0.0.1:5432/test"),
        ("postgresql+psycopg2://u:s3cret@db.example/studies", "postgresql+psycopg2://u:***@db.example/studies"),
        ("mysql+pymysql://u:s3cret%40x@h/db?charset=utf8", "mysql+pymysql://u:***@h/db?charset=utf8"),
        ("postgresql://:s3cret@h/db", "postgresql://:***@h/db"),
        ("postgresql://h/db?password=s3cret&sslmode=require", "postgresql://h/db?password=***&sslmode=require"),
        ("http://user:s3cret@127.0.0.1:8000/v1", "http://user:***@127.0.0.1:8000/v1"),
        ("https://llm.example/v1?api_key=s3cret", "https://llm.example/v1?api_key=***"),
        ("redis://:s3cret@localhost:6379/0", "redis://:***@localhost:6379/0"),
        # parsers disagree on where such passwords end: the whole user info goes
        ("postgresql://u:s3@cret@h/db", "postgresql://u:***@h/db"),
        ("postgresql://u:s3/cret@h/db", "postgresql://u:***@h/db"),
        ("http://u:s3/cret@h/v1", "http://u:***@h/v1"),
        ("postgresql://u:s3 cret@h/db", "postgresql://u:***@h/db"),
    ],
)
def test_redact_url_hides_the_password_and_keeps_the_rest(url: str, expected: str) -> None:
    assert redact_url(url) == expected
    assert "s3" not in redact_url(url) and "cret" not in redact_url(url)


@pytest.mark.parametrize(
    "url",
    [
        "postgresql://postgres@127.0.0.1:5432/test",
        "sqlite:///logs/study.db",
        "logs/optuna/tgrpo-armait-UavMec-v0.log",
        "http://127.0.0.1:6333",
        "postgresql://u@h/db?options=-csearch_path%3Dstudies",
        "",
    ],
)
def test_redact_url_leaves_urls_without_secrets_alone(url: str) -> None:
    assert redact_url(url) == url


def test_redact_argv_and_text() -> None:
    argv = ["armait", "tune", "--storage", "postgresql://u:s3cret@h/db", "--storage=mysql://u:s3cret@h/db", "-n", "5"]
    assert redact_argv(argv) == [
        "armait", "tune", "--storage", "postgresql://u:***@h/db", "--storage=mysql://u:***@h/db", "-n", "5",
    ]  # fmt: skip
    # a password with a space stays inside its argument
    assert redact_argv(["postgresql://u:s3 cret@h/db"]) == ["postgresql://u:***@h/db"]
    text = "connect to 'postgresql://u:s3cret@h/db' failed (http://a:s3cret@b/v1)"
    assert redact_text(text) == "connect to 'postgresql://u:***@h/db' failed (http://a:***@b/v1)"


def test_redacted_command_reads_the_process_command_line(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sys, "orig_argv", ["python", "train.py", "--storage", "postgresql://u:s3cret@h/db"])
    assert redacted_command() == "python train.py --storage postgresql://u:***@h/db"


def test_split_storage_hands_rl_zoo_the_redacted_url() -> None:
    from armait.zoo.experiment import split_storage

    url = "postgresql://u:s3cret@h/db"
    argv, storage = split_storage(["--algo", "a2c", "--storage", url, "-optimize"])
    assert storage == url and argv == ["--algo", "a2c", "--storage", "postgresql://u:***@h/db", "-optimize"]
    argv, storage = split_storage(["--stor=" + url])  # rl-zoo's argparse takes abbreviations
    assert storage == url and argv == ["--stor=postgresql://u:***@h/db"]
    assert split_storage(["--study-name", "x"]) == (["--study-name", "x"], None)


def test_storage_errors_name_the_url_without_its_password() -> None:
    from armait.zoo.tune import make_storage

    with pytest.raises(ValueError, match="storage must be") as raised:
        make_storage("redis://user:s3cret@localhost:6379")
    assert "user:***@localhost" in str(raised.value) and PASSWORD not in str(raised.value)


def test_tune_takes_the_storage_from_the_environment(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from armait import cli
    from armait.zoo import cli as zoo_cli
    from armait.zoo import tune

    assert zoo_cli.STORAGE_ENV == tune.STORAGE_ENV == "ARMAIT_STORAGE"
    monkeypatch.setenv("ARMAIT_STORAGE", "redis://user:s3cret@localhost/0")
    assert tune.resolve_storage(None) == "redis://user:s3cret@localhost/0"
    assert tune.resolve_storage("flag.log") == "flag.log"  # the flag wins
    # a bad value exits 2 naming where it came from, with the password redacted
    assert cli.main(["tune", "--env", "CartPole-v1"]) == 2
    error = capsys.readouterr().err
    assert "ARMAIT_STORAGE" in error and "user:***@localhost" in error and PASSWORD not in error
    assert cli.main(["tune", "--env", "CartPole-v1", "--storage", "mongodb://u:s3cret@h/x"]) == 2
    error = capsys.readouterr().err
    assert "--storage" in error and "u:***@h" in error and PASSWORD not in error
    monkeypatch.setenv("ARMAIT_STORAGE", "")  # empty means unset
    assert tune.resolve_storage(None) is None


def test_llm_url_errors_are_redacted() -> None:
    from armait_rag.llm import LLMConfig

    with pytest.raises(ValueError, match="llm url") as raised:
        LLMConfig(url="ftp://user:s3cret@llm.example/v1", model="m")
    assert "user:***@llm.example" in str(raised.value) and PASSWORD not in str(raised.value)
