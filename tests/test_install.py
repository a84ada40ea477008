"""What the wheel installs: every package folder of the repository, under names that no PyPI package of its own
uses (the folders ``envs/`` and ``rag/`` install as ``armait_envs`` and ``armait_rag``: PyPI has an ``envs`` and a
``rag`` package, and a wheel that installed either name would break the other)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest
from test_layers import PACKAGE_FOLDERS

tomllib = pytest.importorskip("tomllib", reason="tomllib (reads pyproject.toml) needs Python 3.11")

ROOT = Path(__file__).resolve().parents[1]
SETUPTOOLS = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]
#: The names a wheel of this project may install at the top level (beside its .dist-info folder).
OWN_NAMES = {"armait", "armait_envs", "armait_policies", "armait_rag", "sb3_tgrpo", "zoo_configs"}


def package_folder(package: str) -> Path:
    """The folder a dotted package name installs from, under ``tool.setuptools.package-dir``."""
    top, *rest = package.split(".")
    return ROOT.joinpath(SETUPTOOLS["package-dir"].get(top, top), *rest)


def test_every_package_folder_is_installed_under_its_own_name() -> None:
    folders = {
        path.parent.relative_to(ROOT).as_posix()
        for path in ROOT.rglob("__init__.py")
        if not {".venv", "tests", "runs", "build", "demo_out"} & set(path.relative_to(ROOT).parts)
    }
    assert {package_folder(name).relative_to(ROOT).as_posix() for name in SETUPTOOLS["packages"]} == folders
    assert {name.split(".")[0] for name in SETUPTOOLS["packages"]} == OWN_NAMES
    assert SETUPTOOLS["package-dir"] == PACKAGE_FOLDERS  # the mapping the layering checks read


def test_the_wheel_installs_beside_pypis_envs(tmp_path: Path) -> None:
    """Build the wheel, install it into a fresh venv beside PyPI's ``envs``, and import both from elsewhere than
    the repository. The fresh venv reads the third-party dependencies from this interpreter's site-packages (appended
    to its path, so that its own packages come first; no ``.pth`` file of this venv runs there)."""
    downloads = tmp_path / "downloads"
    fetched = subprocess.run(
        [sys.executable, "-m", "pip", "download", "--no-deps", "-q", "-d", str(downloads), "envs"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    if fetched.returncode != 0:
        pytest.skip(f"PyPI's envs package could not be downloaded (no package index here): {fetched.stderr[-300:]}")
    source = tmp_path / "source"
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, source / name)
    for top in sorted(OWN_NAMES):
        folder = package_folder(top)
        shutil.copytree(folder, source / folder.name, ignore=shutil.ignore_patterns("__pycache__"))
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path), "."],
        cwd=source,
        check=True,
        capture_output=True,
        timeout=300,
    )
    (wheel,) = tmp_path.glob("armait-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        tops = {name.split("/")[0] for name in archive.namelist()}
    assert {top for top in tops if not top.endswith(".dist-info")} == OWN_NAMES

    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    (envs_wheel,) = downloads.glob("envs-*.whl")
    subprocess.run(
        [python, "-m", "pip", "install", "--no-deps", "--no-index", "-q", str(wheel), str(envs_wheel)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    site = Path(
        subprocess.run(
            [python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
            check=True,
            capture_output=True,
            text=True,
            timeout=60,
        ).stdout.strip()
    )
    (site / "dependencies.pth").write_text(sysconfig.get_path("purelib") + "\n", encoding="utf-8")
    code = (
        "import envs, armait_envs, armait_rag, armait.recipes\n"
        "from envs import validate_boolean\n"
        "import gymnasium as gym\n"
        "assert validate_boolean('true') is True\n"
        "env = gym.make('armait/UavMec-v0', n_ues=5, n_uavs=2, n_slots=3)\n"
        "env.reset(seed=0)\n"
        "print(envs.__file__, armait_envs.__file__, armait_rag.__file__, sep='\\n')\n"
    )
    environment = {key: value for key, value in os.environ.items() if key not in ("PYTHONPATH", "PYTHONHOME")}
    environment["HAYSTACK_TELEMETRY_ENABLED"] = "False"
    result = subprocess.run(
        [python, "-c", code], cwd=tmp_path, env=environment, capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stderr[-2000:]
    files = [Path(line) for line in result.stdout.split()]
    assert files[0] == site / "envs" / "__init__.py"  # PyPI's
    assert files[1:] == [site / "armait_envs" / "__init__.py", site / "armait_rag" / "__init__.py"]
