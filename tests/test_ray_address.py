"""The Ray engine's address (issue 39 item 8): an address where nothing answers is refused at once (Ray itself retries
it for ever), ``RAY_ADDRESS`` is honoured and said on stderr, a local Ray is always a new one, and Ray's advice names
armait's flags. A stand-in ``ray`` module records what the launcher asks of Ray, so no cluster starts here."""

from __future__ import annotations

import socket
import sys
import types
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from armait.cli import main
from armait.experiments.engines import armait_advice, open_launcher, probe_ray_address

#: Ray's own words when no cluster is found (ray._private.services)
RAY_ADVICE = (
    "Could not find any running Ray instance. Please specify the one to connect to by setting `--address` flag or "
    "`RAY_ADDRESS` environment variable."
)


def _closed_port() -> int:
    """A loopback port nothing listens on (bound, then closed)."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture
def listening() -> Iterator[str]:
    """``127.0.0.1:<port>`` of a socket that accepts connections (the probe's side of a cluster's head)."""
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(8)
        yield f"127.0.0.1:{server.getsockname()[1]}"


@pytest.fixture
def fake_ray(monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    """A stand-in ``ray`` module; ``calls["init"]`` holds the keyword arguments of each ``ray.init``."""
    calls: dict[str, Any] = {"init": [], "raise": None}
    ray = types.ModuleType("ray")

    def init(**kwargs: Any) -> None:
        calls["init"].append(kwargs)
        if calls["raise"] is not None:
            raise calls["raise"]

    ray.init = init  # type: ignore[attr-defined]
    ray.is_initialized = lambda: False  # type: ignore[attr-defined]
    ray.remote = lambda **options: lambda function: function  # type: ignore[attr-defined]
    ray.shutdown = lambda: None  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "ray", ray)
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    return calls


def test_an_address_where_nothing_listens_is_refused_at_once() -> None:
    port = _closed_port()
    with pytest.raises(ValueError) as refused:
        probe_ray_address(f"127.0.0.1:{port}")
    message = str(refused.value)
    assert message.startswith(f"--ray-address '127.0.0.1:{port}': no Ray cluster answers at 127.0.0.1:{port}")
    assert f"ray start --head --port {port}" in message and "leave --ray-address out" in message
    with pytest.raises(ValueError, match="is not a Ray cluster's address: give host:port"):
        probe_ray_address("127.0.0.1")


def test_reproduce_with_a_dead_ray_address_is_an_error_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], fake_ray: dict[str, Any]
) -> None:
    out = tmp_path / "out"
    argv = ["reproduce", "table5", "--smoke", "--seeds", "0", "--engine", "ray", "--out", str(out)]
    # before: `--ray-address 127.0.0.1:1` never returned (killed after 600 s, Ray's C++ warnings every 35 s)
    assert main([*argv, "--ray-address", "127.0.0.1:1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("armait reproduce: error: --ray-address '127.0.0.1:1': no Ray cluster answers") and (
        len(err.splitlines()) == 1
    ), err
    assert fake_ray["init"] == [] and not out.exists()


def test_ray_address_from_the_environment_is_honoured_and_said(
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    fake_ray: dict[str, Any],
    listening: str,
    tmp_path: Path,
) -> None:
    monkeypatch.setenv("RAY_ADDRESS", listening)
    launcher = open_launcher("ray", 2)
    # before: ray.init(num_cpus=2) joined the cluster RAY_ADDRESS named without a word
    assert fake_ray["init"] == [{"address": listening, "include_dashboard": False, "logging_level": "WARNING"}]
    assert f"joining the Ray cluster at {listening} that RAY_ADDRESS names" in capsys.readouterr().err
    assert launcher.address == listening  # type: ignore[attr-defined]
    monkeypatch.setenv("RAY_ADDRESS", f"127.0.0.1:{_closed_port()}")
    assert main(["reproduce", "table5", "--smoke", "--engine", "ray", "--out", str(tmp_path / "out")]) == 2
    assert "error: RAY_ADDRESS '127.0.0.1:" in capsys.readouterr().err


def test_a_local_ray_never_joins_a_cluster_left_running(fake_ray: dict[str, Any]) -> None:
    open_launcher("ray", 3)
    # "local": without it, Ray joins the cluster `ray start` recorded in /tmp/ray
    assert fake_ray["init"] == [
        {"address": "local", "num_cpus": 3, "include_dashboard": False, "logging_level": "WARNING"}
    ]


def test_rays_advice_is_given_in_armaits_flags(fake_ray: dict[str, Any]) -> None:
    fake_ray["raise"] = ConnectionError(RAY_ADVICE)
    with pytest.raises(ValueError) as refused:
        open_launcher("ray", 1, "auto")  # "auto" with nothing recorded: Ray answers at once
    message = str(refused.value)
    assert message.startswith("--ray-address 'auto': cannot join the Ray cluster: Could not find any running Ray")
    assert "armait's `--ray-address` flag or `RAY_ADDRESS`" in message and "`--address` flag" not in message
    assert armait_advice("set the `--address` flag") == "set armait's `--ray-address` flag"
