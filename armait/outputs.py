"""The files armait writes: whole or not at all (:func:`atomic_write_bytes`, :func:`write_json`), into output folders
checked before any work (:func:`check_output_folder`) whose manifest (:data:`MANIFEST`) says which files are armait's,
and the route tables and plots of data-collection plans."""

from __future__ import annotations

import csv
import functools
import importlib.util
import io
import json
import os
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path, PurePosixPath
from typing import Any

from armait.locks import LOCK_NAME


def atomic_write_bytes(path: Path, payload: bytes) -> None:
    """Write through a temporary file in the same folder, so an existing file is never left half-written.

    The file gets the permissions an ordinary write would give it: those of the file it replaces, else the umask's
    (``mkstemp`` alone would leave every output readable by its owner only).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(handle, "wb") as stream:
            stream.write(payload)
            stream.flush()
            os.fsync(stream.fileno())  # on disk before the rename, so a crash leaves the old file or the new one
        os.chmod(temporary, path.stat().st_mode & 0o7777 if path.exists() else 0o666 & ~current_umask())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def plain(value: Any) -> Any:
    """Mappings as dicts and tuples as lists, which is what JSON and ``yaml.safe_load`` give back."""
    if isinstance(value, Mapping):
        return {key: plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(item) for item in value]
    return value


def write_json(path: Path, data: Any, default: Callable[[Any], Any] | None = None) -> None:
    """Write ``data`` as indented JSON, atomically.

    :param default: turns a value JSON cannot hold into one it can (``json.dumps``'s ``default``)
    """
    atomic_write_bytes(path, (json.dumps(data, indent=1, default=default) + "\n").encode())


def check_output_folder(folder: str | os.PathLike[str], option: str) -> Path:
    """Refuse, before any work, an output folder that could not be made or written: an empty name (which would mean
    the current folder), a link to nothing, an existing file, a path under a file, a place without write permission.

    The probe creates (and removes) a folder in the nearest existing folder on the way, the one test that holds for
    every cause: permissions, a read-only file system, ``/proc``. Nothing is left behind.

    :param folder: the folder; it need not exist.
    :param option: the option that named it (``--out``), for the message.
    :return: ``folder`` as a path.
    :raises ValueError: naming the option, the path and what is wrong.
    """
    if not str(folder).strip():
        raise ValueError(f"{option} is empty: name a folder")
    path = Path(folder)
    if path.is_symlink() and not path.exists():  # else the command would run, then fail to make the folder
        raise ValueError(
            f"{option} {str(path)!r} is a link to {os.readlink(path)!r}, which does not exist: remove the link or "
            f"choose another {option}"
        )
    if path.exists() and not path.is_dir():
        raise ValueError(f"{option} {str(path)!r} exists and is not a folder")
    existing = path.resolve()
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise ValueError(f"{option} {str(path)!r} cannot be created: {str(existing)!r} is a file, not a folder")
    check_output_target(path, option)  # never into the installed package, its shipped checkpoints among its files
    try:
        Path(tempfile.mkdtemp(prefix=".armait-write-test.", dir=existing)).rmdir()
    except OSError as error:
        raise ValueError(f"{option} {str(path)!r} is not writable: {error.strerror or error} ({existing})") from None
    return path


#: The packages this project installs: no command writes into them (their files are the program, its shipped
#: checkpoints and its hyperparameter files), whatever an output option names.
PACKAGES = ("armait", "armait_envs", "armait_rag", "sb3_tgrpo", "armait_policies", "zoo_configs")


@functools.lru_cache(maxsize=1)
def package_folders() -> tuple[Path, ...]:
    """The folders of :data:`PACKAGES` as installed (found without importing them, so no command pays for torch)."""
    folders = []
    for name in PACKAGES:
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.submodule_search_locations:
            folders.extend(Path(location).resolve() for location in spec.submodule_search_locations)
    return tuple(folders)


def protected_folders() -> list[Path]:
    """The folders no output may lie in: :func:`package_folders`, and the shipped checkpoint folder wherever
    :data:`armait.checkpoint_io.SHIPPED_FOLDER` says it is (tests point it elsewhere; looked up, not imported, since
    that module writes through this one)."""
    folders = list(package_folders())
    checkpoint_io = sys.modules.get("armait.checkpoint_io")
    if checkpoint_io is not None:
        folders.append(Path(checkpoint_io.SHIPPED_FOLDER).resolve())
    return folders


def check_output_target(
    path: str | os.PathLike[str], option: str, inputs: Mapping[str, str | os.PathLike[str] | None] | None = None
) -> Path:
    """Refuse an output (a file or a folder) that is, or lies in, an installed package (a shipped checkpoint such as
    ``armait/checkpoints/dc50.pt`` among its files), or that is one of the same command's input files.

    Links are followed, so a link to a shipped file or to an input is that file. Checked before any work, so
    nothing is computed for an output that will be refused.

    :param path: the output file or folder; it need not exist.
    :param option: the option that named it (``--json``), for the message.
    :param inputs: the command's input files by the option that named them (``{"--instances": ...}``); ``None``
        values are skipped.
    :return: ``path`` as a path.
    :raises ValueError: naming the option, the path, and the package or the input it would overwrite.
    """
    target = Path(path).resolve()
    for folder in protected_folders():
        if target == folder or folder in target.parents:
            raise ValueError(
                f"{option} {str(path)!r} lies in the installed package folder {str(folder)!r}, whose files (the "
                "shipped checkpoints among them) no armait command writes: choose a path outside it"
            )
    for input_option, value in (inputs or {}).items():
        if value is None or not str(value).strip():
            continue
        source = Path(value)
        same = target == source.resolve()
        if not same and target.exists() and source.exists():
            same = os.path.samefile(target, source)  # a hard link is the same file too
        if same:
            raise ValueError(
                f"{option} {str(path)!r} is the {input_option} file: writing it would destroy the input; choose "
                "another path"
            )
    return Path(path)


#: The list of the files an armait command wrote into an output folder, kept in that folder. ``--force`` replaces
#: or overwrites only files it lists, so nothing a user put there is ever deleted.
MANIFEST = ".armait-manifest.json"


def manifest_files(folder: Path) -> set[str]:
    """The files (paths relative to ``folder``, ``/``-separated) that ``folder``'s manifest lists as armait's; empty
    when it has none, or one that is not a manifest (then nothing in the folder counts as armait's)."""
    try:
        record = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return set()
    files = record.get("files") if isinstance(record, dict) else None
    if not isinstance(files, list) or not all(isinstance(name, str) for name in files):
        return set()
    return set(files)


def foreign_entries(folder: Path, only: Iterable[str] | None = None) -> list[str]:
    """What in ``folder`` no armait command wrote: entries its manifest does not list, sorted.

    A listed file that has become a link or a folder is foreign too; folders count as armait's only on the way to a
    listed file. Links are never followed.

    :param folder: an existing folder.
    :param only: look at these relative paths only (those a command would overwrite); ``None``: everything in it.
    :return: relative paths, ``/``-separated.
    """
    listed = manifest_files(folder) | {MANIFEST, LOCK_NAME}  # the lock is armait's while a command writes here
    parents = {str(PurePosixPath(name).parent) for name in listed} - {"."}
    parents |= {str(parent) for name in parents for parent in PurePosixPath(name).parents} - {"."}
    if only is not None:
        names = [name for name in only if os.path.lexists(folder / name)]
    else:
        names = [
            str(PurePosixPath(os.path.relpath(os.path.join(root, entry), folder)))
            for root, dirs, files in os.walk(folder)
            for entry in dirs + files
        ]
    foreign = []
    for name in names:
        path = folder / name
        if path.is_symlink():
            foreign.append(name)
        elif path.is_dir():
            if name not in parents:
                foreign.append(name)
        elif name not in listed:
            foreign.append(name)
    return sorted(foreign)


def refuse_foreign(
    folder: Path,
    option: str,
    only: Iterable[str] | None = None,
    rule: str = "--force replaces only armait's own files",
) -> None:
    """Refuse to replace ``folder``'s files (``--force``) when any is not armait's (:func:`foreign_entries`).

    :param rule: what the command replaces, for the message
    :raises ValueError: naming the option, the folder, the first foreign entry and how many more there are.
    """
    foreign = foreign_entries(folder, only)
    if foreign:
        more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
        raise ValueError(
            f"{option} {str(folder)!r} holds {foreign[0]!r}{more}, which no armait command wrote there (its "
            f"{MANIFEST} does not list it); {rule}: move them or choose another {option}"
        )


def replace_folder(work: Path, out: Path) -> None:
    """Put the finished folder ``work`` at ``out`` (a sibling of it), replacing an earlier ``out`` as a whole: the
    earlier one is moved aside first and removed only once ``work`` is in place, so a failure leaves it where it was.

    :param work: the folder built in full
    :param out: where it goes
    """
    out.parent.mkdir(parents=True, exist_ok=True)
    if not out.exists():
        os.rename(work, out)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{out.name}.replaced.", dir=work.parent))
    os.rename(out, old / out.name)
    try:
        os.rename(work, out)
    except BaseException:
        os.rename(old / out.name, out)
        old.rmdir()
        raise
    shutil.rmtree(old, ignore_errors=True)


def write_manifest(folder: Path, command: str, files: Iterable[str]) -> None:
    """Record ``files`` (relative to ``folder``) as written by ``command``, besides those the manifest already lists;
    only files that are there are listed (atomic: the old manifest or the new one, never half of one)."""
    names = manifest_files(folder) | {str(PurePosixPath(Path(name))) for name in files}
    names = sorted(name for name in names - {MANIFEST, LOCK_NAME} if (folder / name).is_file())
    write_json(folder / MANIFEST, {"command": f"armait {command}", "files": names})


def files_under(folder: Path) -> list[str]:
    """Every regular file under ``folder`` (links not followed), relative and ``/``-separated."""
    return sorted(
        str(PurePosixPath(os.path.relpath(os.path.join(root, name), folder)))
        for root, _, files in os.walk(folder)
        for name in files
        if not os.path.islink(os.path.join(root, name))
    )


def current_umask() -> int:
    """The process's umask (reading it means setting it, so it is set straight back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def save_route_plot(path: Path, instance: dict[str, Any], info: dict[str, Any], name: str) -> None:
    """Save the routes of a final ``info`` as a PNG titled with the planner's name and energy."""
    from armait_envs.plotting import (
        plot_routes,  # lazy: every command imports this module, and matplotlib takes seconds
    )

    title = f"{name}: {info['energy_wh']:.1f} Wh, {info['uncollected']} uncollected"
    figure = plot_routes(instance, info["routes"], title=title)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=120)
    atomic_write_bytes(path, buffer.getvalue())


#: Columns of the data-collection energy table: (row key, header, format).
ROUTE_COLUMNS = (
    ("energy_wh", "energy (Wh)", "{:.2f}"),
    ("flight_wh", "flight (Wh)", "{:.2f}"),
    ("hover_wh", "hover (Wh)", "{:.2f}"),
    ("uncollected", "uncollected", "{:g}"),
    ("solve_time_s", "solve time (s)", "{:.2f}"),
)


def route_row(name: str, infos: list[dict[str, Any]], label: str = "solver") -> dict[str, Any]:
    """Mean figures of a data-collection planner over episodes (final ``info`` dicts): the env's result row
    (``armait_envs.contract.ArmaitEnv.result_row``), which holds the :data:`ROUTE_COLUMNS` and more."""
    from armait_envs.data_collection import UavDataCollectionEnv  # lazy: every command imports this module, numpy-free

    return UavDataCollectionEnv.result_row(name, infos, label=label)


def write_tables(
    out: Path, rows: list[dict[str, Any]], columns: tuple[tuple[str, str, str], ...], label: str = "solver"
) -> str:
    """Write ``energy.md`` (Markdown) and ``energy.csv`` into ``out``; return the Markdown table.

    Only ``columns`` are written: a result row also holds the keys every env's row shares (``armait_envs.contract``).
    """
    lines = [
        "| " + " | ".join([label, *(header for _, header, _ in columns)]) + " |",
        "|" + "---|" * (len(columns) + 1),
    ]
    for row in rows:
        cells = [str(row[label]), *(fmt.format(row[key]) for key, _, fmt in columns)]
        lines.append("| " + " | ".join(cells) + " |")
    table = "\n".join(lines) + "\n"
    atomic_write_bytes(out / "energy.md", table.encode())
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=[label, *(key for key, _, _ in columns)], extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_bytes(out / "energy.csv", buffer.getvalue().encode())
    return table
