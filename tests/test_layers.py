"""The layering rules: ``envs``, ``rag``, ``armait_policies`` and ``sb3_tgrpo`` sit below the application (none
imports ``armait``), ``sb3_tgrpo`` is only the algorithm, and the shipped rl-zoo configs resolve without the working
directory.

Imports are read from the source with :mod:`ast`, every ``import`` statement included (those inside functions too),
so a lazy import cannot hide a dependency.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: What the algorithm package may hold: sb3-contrib's shape (algorithm, buffer, KL, policy aliases).
ALGORITHM_MODULES = {"__init__.py", "tgrpo.py", "buffers.py", "kl.py", "policies.py"}
#: Project packages (and rl-zoo) the algorithm package must not import.
NOT_IN_ALGORITHM = {"envs", "rag", "armait", "armait_cli", "rl_zoo3"}
#: The packages below the application: none may import ``armait``.
LOWER_PACKAGES = ("envs", "rag", "armait_policies", "sb3_tgrpo")
PROJECT_PACKAGES = {"armait", "armait_policies", "envs", "rag", "sb3_tgrpo"}


def is_project_module(name: str) -> bool:
    """Whether ``name`` is a module or package of the repository."""
    path = ROOT.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def imported_modules(path: Path) -> set[str]:
    """Every module ``path`` imports, at module level or inside a function, as absolute dotted names.

    :param path: a Python source file of the repository.
    :return: the imported module names (``from a.b import c`` gives ``a.b`` and ``a.b.c``).
    """
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join([*base, node.module] if node.module else base)
            else:
                module = node.module or ""
            names.add(module)
            # "from armait import cli" imports the module armait.cli; "from rag.redact import redact_url" does not
            names.update(
                f"{module}.{alias.name}" for alias in node.names if is_project_module(f"{module}.{alias.name}")
            )
    return names


def top_level(names: set[str]) -> set[str]:
    return {name.split(".")[0] for name in names}


def sources(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def test_algorithm_package_holds_only_the_algorithm() -> None:
    assert {path.name for path in sources("sb3_tgrpo")} == ALGORITHM_MODULES
    assert not [path for path in (ROOT / "sb3_tgrpo").iterdir() if path.is_dir() and path.name != "__pycache__"]


@pytest.mark.parametrize("path", sources("sb3_tgrpo"), ids=lambda path: path.name)
def test_algorithm_imports_nothing_of_the_application(path: Path) -> None:
    imported = top_level(imported_modules(path))
    assert not imported & NOT_IN_ALGORITHM, f"{path.name} imports {sorted(imported & NOT_IN_ALGORITHM)}"
    if path.name != "policies.py":  # the MaitPolicy alias, imported on first access
        assert "armait_policies" not in imported, f"{path.name} imports armait_policies"


@pytest.mark.parametrize("package", LOWER_PACKAGES)
def test_a_lower_package_imports_nothing_of_the_application(package: str) -> None:
    """The envs, rag, the policies and the algorithm are usable without the application: none imports ``armait``."""
    reached = {
        path.relative_to(ROOT).as_posix(): sorted(
            name for name in imported_modules(path) if name.split(".")[0] == "armait"
        )
        for path in sources(package)
    }
    assert {where: names for where, names in reached.items() if names} == {}


def test_importing_rag_loads_no_application_module() -> None:
    """The import-time check: rag's modules (and the ``armait plan`` command on top of them) load neither the zoo
    layer's trainer nor the main job."""
    code = (
        "import sys, armait.plan_cli, rag.agent, rag.spec, rag.mission, rag.cards, rag.redact\n"
        "bad = sorted(m for m in sys.modules if m in ('rl_zoo3', 'armait.pipeline', 'armait.run', 'armait.cli')"
        " or m.startswith(('armait.zoo.experiment', 'armait.zoo.tune', 'armait.zoo.enjoy')))\n"
        "print(','.join(bad))\n"
    )
    env = {**os.environ, "HAYSTACK_TELEMETRY_ENABLED": "False"}
    result = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300, check=True
    )
    assert result.stdout.strip() == "", result.stdout


def test_zoo_configs_resolve_without_the_working_directory(tmp_path: Path) -> None:
    """The shipped configs are package data found through the package, from any working directory."""
    code = "from armait.zoo.registry import zoo_config_dir; print(zoo_config_dir())"
    env = {key: value for key, value in os.environ.items() if key != "ARMAIT_ZOO_CONFIGS"}
    result = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120, check=True
    )
    folder = Path(result.stdout.strip())
    assert folder.is_absolute() and (folder / "tgrpo.yml").is_file(), folder
    assert {path.name for path in folder.glob("*.yml")} >= {"tgrpo.yml", "ppo.yml", "a2c.yml", "sac.yml", "ddpg.yml"}


def test_zoo_configs_are_declared_package_data() -> None:
    """What a wheel ships: the top-level zoo_configs package and its package data cover every shipped config."""
    import fnmatch

    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11

    patterns = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["zoo_configs"]
    assert (
        "zoo_configs"
        in tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]["include"]
    )
    for path in (ROOT / "zoo_configs").glob("*.yml"):
        relative = path.relative_to(ROOT / "zoo_configs").as_posix()
        assert any(fnmatch.fnmatch(relative, pattern) for pattern in patterns), relative


def test_zoo_config_dir_takes_an_explicit_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from armait.zoo.experiment import with_defaults
    from armait.zoo.registry import ZOO_CONFIGS_ENV, zoo_config_dir

    (tmp_path / "tgrpo.yml").write_text("{}\n")
    monkeypatch.setenv(ZOO_CONFIGS_ENV, str(tmp_path))
    assert zoo_config_dir() == tmp_path
    assert with_defaults([])[-2:] == ["--conf-file", str(tmp_path / "tgrpo.yml")]
    monkeypatch.setenv(ZOO_CONFIGS_ENV, str(tmp_path / "missing"))
    with pytest.raises(ValueError, match="ARMAIT_ZOO_CONFIGS"):
        zoo_config_dir()
