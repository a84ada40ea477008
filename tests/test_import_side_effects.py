"""Importing the packages changes nothing in the process: no environment variable, no matplotlib backend.

The checks run in fresh interpreters with a clean environment, since the test process has long imported everything.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SWITCHES = ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE", "HAYSTACK_TELEMETRY_ENABLED")


def _run_clean(code: str, home: Path) -> dict:
    """Run ``code`` (which prints one JSON object) with none of the switches set and a non-default backend."""
    env = {key: value for key, value in os.environ.items() if key not in SWITCHES and not key.startswith("MPL")}
    # svg is not what matplotlib picks by itself, so a module that chose a backend would show
    env.update(MPLBACKEND="svg", HOME=str(home))
    result = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300, check=True
    )
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_importing_rag_and_plotting_sets_nothing(tmp_path: Path) -> None:
    code = (
        "import json, os, matplotlib\n"
        "import armait_rag, armait_rag.spec, armait_rag.mission, armait_envs, armait_envs.plotting\n"
        f"print(json.dumps({{'env': {{k: os.environ.get(k) for k in {SWITCHES!r}}}, "
        "'backend': matplotlib.get_backend()}))\n"
    )
    seen = _run_clean(code, tmp_path)
    assert seen["env"] == dict.fromkeys(SWITCHES), seen
    assert seen["backend"].lower() == "svg", seen


def test_haystack_modules_switch_telemetry_off_and_leave_the_hub_alone(tmp_path: Path) -> None:
    code = (
        "import json, os\n"
        "import armait_rag.knowledge_base, armait_rag.agent\n"
        "from haystack.telemetry import _telemetry\n"
        f"print(json.dumps({{'env': {{k: os.environ.get(k) for k in {SWITCHES!r}}}, "
        "'telemetry': _telemetry.telemetry is not None}))\n"
    )
    seen = _run_clean(code, tmp_path)
    assert seen["telemetry"] is False, seen
    assert seen["env"] == {"HF_HUB_OFFLINE": None, "TRANSFORMERS_OFFLINE": None, "HAYSTACK_TELEMETRY_ENABLED": "False"}
    assert not (tmp_path / ".haystack").exists()  # telemetry would have written a user id there


def _quiet_call_line(body: list[ast.stmt]) -> int | None:
    for node in body:
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Call):
            function = node.value.func
            if isinstance(function, ast.Name) and function.id == "quiet_haystack":
                return node.lineno
    return None


def _haystack_imports(body: list[ast.stmt]) -> list[int]:
    return [
        node.lineno
        for node in body
        if (isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "haystack")
        or (isinstance(node, ast.Import) and any(alias.name.split(".")[0] == "haystack" for alias in node.names))
    ]


@pytest.mark.parametrize("path", sorted((ROOT / "rag").glob("*.py")), ids=lambda path: path.name)
def test_every_haystack_import_follows_quiet_haystack(path: Path) -> None:
    """The telemetry switch comes before a module's first Haystack import; a lazy import in a function needs its own
    switch unless the module switched it when it was imported."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    module_call = _quiet_call_line(tree.body)
    scopes = [tree.body]
    if module_call is None:
        scopes += [node.body for node in ast.walk(tree) if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))]
    for body in scopes:
        imports = _haystack_imports(body)
        if imports:
            call = _quiet_call_line(body)
            assert call is not None and call < min(imports), f"{path.name}:{min(imports)} imports haystack first"


def test_offline_hub_restores_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    from armait_rag.offline import offline_hub

    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    monkeypatch.setenv("TRANSFORMERS_OFFLINE", "0")  # the user's own choice wins and survives
    with offline_hub():
        assert os.environ["HF_HUB_OFFLINE"] == "1" and os.environ["TRANSFORMERS_OFFLINE"] == "0"
    assert "HF_HUB_OFFLINE" not in os.environ and os.environ["TRANSFORMERS_OFFLINE"] == "0"
