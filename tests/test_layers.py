"""The layering rules: ``armait_envs``, ``armait_rag`` (the folders envs/ and rag/), ``armait_policies`` and
``sb3_tgrpo`` sit below the application (none imports ``armait``), ``sb3_tgrpo`` is only the algorithm, no two modules
of the project import each other (directly or through others), and the shipped rl-zoo configs resolve without the
working directory.

Imports are read from the source with :mod:`ast`, every ``import`` statement included (those inside functions and
under ``if TYPE_CHECKING:`` too), so a lazy import cannot hide a dependency.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from collections.abc import Iterator, Mapping
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: What the algorithm package may hold: sb3-contrib's shape (algorithm, buffer, KL, policy aliases).
ALGORITHM_MODULES = {"__init__.py", "tgrpo.py", "buffers.py", "kl.py", "policies.py"}
#: Project packages (and rl-zoo) the algorithm package must not import.
NOT_IN_ALGORITHM = {"armait_envs", "armait_rag", "armait", "armait_cli", "rl_zoo3"}
#: The packages below the application: none may import ``armait``.
LOWER_PACKAGES = ("armait_envs", "armait_rag", "armait_policies", "sb3_tgrpo")
PROJECT_PACKAGES = {"armait", "armait_policies", "armait_envs", "armait_rag", "sb3_tgrpo"}
#: The packages installed from a folder of another name (pyproject.toml's tool.setuptools.package-dir).
PACKAGE_FOLDERS = {"armait_envs": "envs", "armait_rag": "rag"}
FOLDER_PACKAGES = {folder: package for package, folder in PACKAGE_FOLDERS.items()}


def folder_parts(name: str) -> list[str]:
    """The folder path, as parts, of the dotted module or package ``name``."""
    top, *rest = name.split(".")
    return [PACKAGE_FOLDERS.get(top, top), *rest]


def is_project_module(name: str, root: Path = ROOT) -> bool:
    """Whether ``name`` is a module or package of the repository at ``root``."""
    path = root.joinpath(*folder_parts(name))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def module_name(path: Path, root: Path = ROOT) -> str:
    """The dotted name of the module at ``path`` (a package's ``__init__.py`` is the package)."""
    top, *rest = path.relative_to(root).with_suffix("").parts
    parts = [FOLDER_PACKAGES.get(top, top), *rest]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_statements(path: Path, root: Path = ROOT) -> Iterator[tuple[str, list[str], list[str]]]:
    """Every import statement of ``path``, at module level or inside a function, relative ones made absolute.

    :param path: a Python source file of the repository at ``root``.
    :param root: the repository.
    :return: per statement, the module it names, the names it imports from that module, and which of those are
        themselves modules of the repository: ``import a.b`` gives ``("a.b", [], [])``, ``from a import b, c`` with
        ``a/b.py`` a file gives ``("a", ["b", "c"], ["a.b"])``.
    """
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    name = module_name(path, root)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, [], []
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join([*base, node.module] if node.module else base)
            else:
                module = node.module or ""
            names = [alias.name for alias in node.names]
            yield module, names, [f"{module}.{name}" for name in names if is_project_module(f"{module}.{name}", root)]


def imported_modules(path: Path) -> set[str]:
    """Every module ``path`` imports, at module level or inside a function, as absolute dotted names.

    :param path: a Python source file of the repository.
    :return: the imported module names (``from a.b import c`` gives ``a.b`` and ``a.b.c``).
    """
    names: set[str] = set()
    for module, _, submodules in import_statements(path):
        # "from armait import cli" imports the module armait.cli; "from armait_rag.redact import redact_url" does not
        names.update([module, *submodules])
    return names


def import_graph(packages: set[str] | tuple[str, ...], root: Path = ROOT) -> dict[str, set[str]]:
    """Module -> the modules of ``packages`` it imports (every statement: module level, in a function, under
    ``TYPE_CHECKING``).

    ``from a import b`` with ``b`` a module is an edge to ``a.b`` alone: the package ``a`` runs first, but that is
    the parent package's import every submodule shares, not a dependency of this module on ``a``'s own code.

    :param packages: the top-level packages whose modules are the graph's nodes.
    :param root: the repository that holds them.
    """
    modules = {
        module_name(path, root): path
        for package in packages
        for path in sorted(root.joinpath(*folder_parts(package)).rglob("*.py"))
    }
    graph = {}
    for name, path in modules.items():
        targets = set()
        for module, names, submodules in import_statements(path, root):
            targets.update(submodules)
            if len(submodules) < len(names) or not names:  # a name defined in ``module`` itself, or ``import module``
                targets.add(module)
        graph[name] = {target for target in targets if target in modules and target != name}
    return graph


def import_circles(graph: Mapping[str, set[str]]) -> list[list[str]]:
    """The import circles of ``graph``: its strongly connected components of more than one module (Tarjan's
    algorithm, iterative), each sorted, in sorted order.

    :param graph: module -> the modules it imports.
    """
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles = []
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, targets = work[-1]
            target = next((target for target in targets if target not in index or target in on_stack), None)
            if target is not None and target not in index:
                index[target] = low[target] = len(index)
                stack.append(target)
                on_stack.add(target)
                work.append((target, iter(sorted(graph.get(target, ())))))
                continue
            if target is not None:  # on the stack: an edge back into the component being built
                low[node] = min(low[node], index[target])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    circles.append(sorted(component))
    return sorted(circles)


def top_level(names: set[str]) -> set[str]:
    return {name.split(".")[0] for name in names}


def sources(package: str) -> list[Path]:
    return sorted(ROOT.joinpath(*folder_parts(package)).rglob("*.py"))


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


def test_nothing_imports_a_folder_by_its_own_name() -> None:
    """``envs`` and ``rag`` are folders, installed as ``armait_envs`` and ``armait_rag``: an ``import envs`` only
    works from the repository's root (where it finds the folder, a second copy of the package beside the installed
    one) and breaks beside PyPI's package of that name. Checked over every Python file of the repository."""
    paths = sorted(path for path in ROOT.rglob("*.py") if not {".venv", "runs", "build"} & set(path.parts))
    offenders = {
        path.relative_to(ROOT).as_posix(): sorted(
            module for module, _, _ in import_statements(path) if module.split(".")[0] in PACKAGE_FOLDERS.values()
        )
        for path in paths
        if path.name != "test_install.py"  # which imports PyPI's envs on purpose
    }
    assert {where: modules for where, modules in offenders.items() if modules} == {}


def test_no_two_modules_import_each_other() -> None:
    """No import circle between the project's modules, counting every import statement: a circle means neither
    module can be read (or tested, or moved) without the other, and a lazy import inside a function that closes one
    only hides it."""
    graph = import_graph(PROJECT_PACKAGES)
    circles = {
        " <-> ".join(circle): {module: sorted(graph[module] & set(circle)) for module in circle}
        for circle in import_circles(graph)
    }
    assert circles == {}


def test_the_circle_check_finds_a_circle_through_any_import(tmp_path: Path) -> None:
    """The check above can fail: a circle closed by a function-level relative import, one under ``TYPE_CHECKING``,
    and a longer one are found; a package importing its submodules, which import each other one way, is none."""
    assert import_circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}) == [["a", "b", "c"]]
    assert import_circles({"a": {"b"}, "b": {"c"}, "c": set()}) == []
    package = tmp_path / "pkg"
    package.mkdir()
    sources = {
        "__init__.py": "from pkg import eager, lazy, typed\n",
        "eager.py": "from pkg import lazy\nfrom pkg.typed import NAME\n",
        "lazy.py": "def load():\n    from . import eager\n",
        "typed.py": "from typing import TYPE_CHECKING\nNAME = 1\nif TYPE_CHECKING:\n    from pkg.eager import lazy\n",
        "free.py": "import pkg\nfrom pkg import typed\n",
    }
    for name, text in sources.items():
        (package / name).write_text(text)
    graph = import_graph(("pkg",), tmp_path)
    assert graph["pkg.free"] == {"pkg", "pkg.typed"} and graph["pkg"] == {"pkg.eager", "pkg.lazy", "pkg.typed"}
    assert import_circles(graph) == [["pkg.eager", "pkg.lazy", "pkg.typed"]]


def test_importing_rag_loads_no_application_module() -> None:
    """The import-time check: rag's modules (and the ``armait plan`` command on top of them) load neither the zoo
    layer's trainer nor the main job."""
    code = (
        "import sys, armait.plan_cli, armait_rag.agent, armait_rag.spec, armait_rag.mission, armait_rag.cards\n"
        "import armait_rag.redact\n"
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

    tomllib = pytest.importorskip("tomllib", reason="tomllib (reads pyproject.toml) needs Python 3.11")

    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    patterns = setuptools["package-data"]["zoo_configs"]
    assert "zoo_configs" in setuptools["packages"]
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
