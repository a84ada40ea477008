"""The files armait writes: whole or not at all (:func:`atomic_write_bytes`, :func:`write_json`), into output folders
checked before any work (:func:`check_output_folder`), and the route tables and plots of data-collection plans."""

from __future__ import annotations

import csv
import io
import json
import os
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any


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
    the current folder), an existing file, a path under a file, a place without write permission.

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
    if path.exists() and not path.is_dir():
        raise ValueError(f"{option} {str(path)!r} exists and is not a folder")
    existing = path.resolve()
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise ValueError(f"{option} {str(path)!r} cannot be created: {str(existing)!r} is a file, not a folder")
    try:
        Path(tempfile.mkdtemp(prefix=".armait-write-test.", dir=existing)).rmdir()
    except OSError as error:
        raise ValueError(f"{option} {str(path)!r} is not writable: {error.strerror or error} ({existing})") from None
    return path


def current_umask() -> int:
    """The process's umask (reading it means setting it, so it is set straight back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def save_route_plot(path: Path, instance: dict[str, Any], info: dict[str, Any], name: str) -> None:
    """Save the routes of a final ``info`` as a PNG titled with the planner's name and energy."""
    from envs.plotting import plot_routes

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
    (``envs.contract.ArmaitEnv.result_row``), which holds the :data:`ROUTE_COLUMNS` and more."""
    from envs.data_collection import UavDataCollectionEnv

    return UavDataCollectionEnv.result_row(name, infos, label=label)


def write_tables(
    out: Path, rows: list[dict[str, Any]], columns: tuple[tuple[str, str, str], ...], label: str = "solver"
) -> str:
    """Write ``energy.md`` (Markdown) and ``energy.csv`` into ``out``; return the Markdown table.

    Only ``columns`` are written: a result row also holds the keys every env's row shares (``envs.contract``).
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
