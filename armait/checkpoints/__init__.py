"""The shipped planner checkpoints (weights-only ``.pt`` files beside this module) and the search presets.

Each checkpoint was trained by one recorded command (docs/pretrained.md). :func:`checkpoint_for` picks the one that
serves an instance size: the smallest ``max_devices`` that holds it. Every shipped file's SHA-256 is listed in
``SHA256SUMS`` (the format of ``sha256sum -c``) and checked whenever the file is read
(:func:`armait.checkpoint_io.read_checkpoint`, which names this folder :data:`armait.checkpoint_io.SHIPPED_FOLDER`);
the package's files are written by no command (``armait set-prior`` refuses an ``--out`` here).

The loaders read every file onto the CPU (``map_location="cpu"``) and then move the planner to their ``device``, so
a checkpoint holds no device and one written on either loads on both.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from armait import checkpoint_io
from armait.checkpoint_io import checkpoint_path, read_checkpoint_file
from armait.devices import torch_device
from armait.mec_continuous import SEARCHES as CONTINUOUS_SEARCHES
from armait.mec_continuous import MecContinuousPlanner
from armait.mec_planner import MecLearnedPlanner
from armait.planner import LearnedPlanner, trained_max_devices

#: name -> the largest N each shipped Case 2 checkpoint is picked for by :func:`checkpoint_for`. Above its trained N a
#: planner decomposes the instance into sectors of one tour each (:mod:`armait.decomposition`), so the N = 200
#: checkpoint also plans every N above 500 (docs/scale.md gives its measured gaps).
SHIPPED: dict[str, int] = {"dc50": 50, "dc100": 100, "dc200": 500}
#: The shipped sector checkpoint: dc200's policy fine-tuned on the sweep sectors it plans above N = 200 (recipe
#: ``dcsec-l6``, one UAV per sector). A shipped Case 2 planner builds its sectors' tours with it (:func:`load_planner`).
SECTOR_SHIPPED = "dcsec"
#: ``load_planner(sectors=SHIPPED_SECTORS)``, the default: the shipped sector checkpoint for a shipped Case 2
#: checkpoint (when installed), and the checkpoint's own policy for any other file.
SHIPPED_SECTORS = "shipped"
#: The shipped Case 1 checkpoint (N = 100 UEs, M = 4, 60 slots). Its candidate features are relative (savings in
#: mean task energies, counts per mean disc), so it plans any MEC instance with the same M and number of slots.
MEC_SHIPPED = "mec100"
#: The shipped continuous Case 1 checkpoint (the paper's heading-and-distance actions, trained at N = 100, M = 4,
#: 60 slots). Its weights depend on neither N nor M, so it flies any N and up to its M UAVs
#: (:class:`armait.mec_continuous.MecContinuousPlanner`).
MEC_CONTINUOUS_SHIPPED = "mec100-continuous"

#: ``--search`` presets, sized for at most about 2 s per instance on this 2-core CPU: a budget of rollout steps
#: (rollouts x N) shared out as (search, n_samples, n_starts) for an instance of N devices.
SEARCH_PRESETS = ("greedy", "sample", "augment", "augment-sample")
ROLLOUT_BUDGET = 3200
#: Local-search polishing (``polish=True``): ``POLISH_BUDGET / N`` candidates, between 1 and ``MAX_POLISHED``.
POLISH_BUDGET = 400
MAX_POLISHED = 4


def polish_count(n_devices: int) -> int:
    """How many candidates ``polish=True`` improves for instances of ``n_devices`` devices."""
    return max(1, min(MAX_POLISHED, POLISH_BUDGET // max(int(n_devices), 1)))


def search_preset(search: str, n_devices: int) -> tuple[str, int, int]:
    """(search, n_samples, n_starts) of a preset for instances of ``n_devices`` devices.

    - ``sample``: the greedy rollout and ``budget / N - 1`` samples;
    - ``augment``: 8 symmetries x ``budget / (8 N)`` POMO starts, greedy;
    - ``augment-sample``: 8 symmetries x 2 starts x (greedy + ``budget / (16 N) - 1`` samples).
    """
    if search not in SEARCH_PRESETS:
        raise ValueError(f"search must be one of {list(SEARCH_PRESETS)}, got {search!r}")
    rollouts = max(1, ROLLOUT_BUDGET // max(int(n_devices), 1))
    if search == "sample":
        return "sample", max(1, rollouts - 1), 1
    if search == "augment":
        return "augment", 1, max(1, rollouts // 8)
    if search == "augment-sample":
        return "augment-sample", max(1, rollouts // 16 - 1), 2
    return "greedy", 1, 1


def shipped_path(name: str) -> Path:
    """The shipped checkpoint ``name``, in :data:`armait.checkpoint_io.SHIPPED_FOLDER`."""
    return checkpoint_io.SHIPPED_FOLDER / f"{name}.pt"


def record_source(metadata: dict[str, Any], path: Path, digest: str, prefix: str = "checkpoint") -> None:
    """Record in a planner's ``metadata`` which file it was loaded from: ``<prefix>`` (the file name, as before),
    ``<prefix>_path`` (absolute) and ``<prefix>_sha256`` (of the bytes read), so a result can say which checkpoint
    flew.

    :param metadata: the planner's metadata, updated in place
    :param path: the checkpoint file
    :param digest: the SHA-256 (hex) of its bytes (:func:`armait.checkpoint_io.read_checkpoint_file`)
    :param prefix: ``checkpoint`` or ``sector_checkpoint``
    """
    metadata[prefix] = path.name
    metadata[f"{prefix}_path"] = str(path.resolve())
    metadata[f"{prefix}_sha256"] = digest


def checkpoint_for(n_devices: int) -> Path:
    """The shipped checkpoint with the smallest ``max_devices >= n_devices``; above every serving size, the one with
    the largest, whose planner decomposes the instance into sectors it serves (:mod:`armait.decomposition`).

    :raises ValueError: when ``n_devices`` is not a positive integer or no checkpoint is shipped
    """
    if isinstance(n_devices, bool) or not isinstance(n_devices, (int, np.integer)) or n_devices < 1:
        raise ValueError(f"n_devices must be a positive integer, got {n_devices!r}")
    available = {name: size for name, size in SHIPPED.items() if shipped_path(name).is_file()}
    if not available:
        raise ValueError(
            "no shipped checkpoint is installed; train one with `armait train-planner` and pass --checkpoint"
        )
    ordered = sorted(available, key=available.__getitem__)
    return shipped_path(next((name for name in ordered if available[name] >= n_devices), ordered[-1]))


def load_mec_planner(path: str | Path | None = None, device: str = "cpu") -> MecLearnedPlanner:
    """Load a Case 1 checkpoint (default: the shipped :data:`MEC_SHIPPED`), SHA-256 checked when it is shipped.

    :param path: the checkpoint (default: the shipped one)
    :param device: the torch device the planner runs on (:func:`armait.devices.resolve_device`)
    :raises ValueError: when a shipped file fails its check, the path names no file, the file is not a Case 1
        planner checkpoint, or ``device`` is not a device of this machine (each naming the argument)
    """
    device = torch_device(device)  # a bad device fails before the file is read
    path = shipped_path(MEC_SHIPPED) if path is None else checkpoint_path(path, "path")
    payload, digest = read_checkpoint_file(path)
    planner = MecLearnedPlanner.from_payload(payload, str(path)).to(device)
    record_source(planner.metadata, path, digest)
    return planner


def load_mec_continuous_planner(
    path: str | Path | None = None, search: str = "priced+grid", device: str = "cpu"
) -> MecContinuousPlanner:
    """Load a continuous Case 1 checkpoint (default: the shipped :data:`MEC_CONTINUOUS_SHIPPED`), SHA-256 checked
    when it is shipped, planning with ``search`` (:data:`armait.mec_continuous.SEARCHES`).

    :param path: the checkpoint (default: the shipped one)
    :param search: ``"priced+grid"`` (what ``armait run`` flies: the lowest energy held out, docs/pretrained.md),
        ``"priced"`` or ``"mean"``
    :param device: the torch device the planner runs on (:func:`armait.devices.resolve_device`)
    :raises ValueError: when a shipped file fails its check, the path names no file, the file is not a continuous
        Case 1 checkpoint, or ``device`` is not a device of this machine (each naming the argument)
    """
    if search not in CONTINUOUS_SEARCHES:  # before the file is read
        raise ValueError(f"search must be one of {list(CONTINUOUS_SEARCHES)}, got {search!r}")
    device = torch_device(device)
    path = shipped_path(MEC_CONTINUOUS_SHIPPED) if path is None else checkpoint_path(path, "path")
    payload, digest = read_checkpoint_file(path)
    planner = MecContinuousPlanner.from_payload(payload, str(path), search).to(device)
    record_source(planner.metadata, path, digest)
    return planner


def load_planner(
    path: str | Path,
    search: str = "greedy",
    n_devices: int | None = None,
    polish: bool = False,
    serve: int | None = None,
    distance_bias: float | None = None,
    device: str = "cpu",
    sectors: str | Path | None = SHIPPED_SECTORS,
) -> LearnedPlanner:
    """Load a checkpoint with a search preset of :data:`SEARCH_PRESETS`.

    The planner plans an instance of at most the trained ``max_devices`` as a whole and a larger one as sweep sectors
    of one tour each (:mod:`armait.decomposition`): at N = 500 the sectors of the N = 200 checkpoint gave better plans
    in less time than the whole instance (docs/scale.md).

    :param n_devices: the largest instance it will plan (sizes the search preset)
    :param polish: improve the :func:`polish_count` cheapest candidates with local search
    :param serve: plan whole instances up to this many devices instead of decomposing them (the policy is rebuilt
        with that many token slots, up to ``n_devices``): a checkpoint evaluated as a whole at more devices than it
        was trained on
    :param distance_bias: alpha of the pointer's distance prior instead of the file's own (``None``: the file's)
    :param device: the torch device the planner runs on (:func:`armait.devices.resolve_device`)
    :param sectors: a checkpoint whose policy builds the tours of the sweep sectors (one trained on sector instances;
        it keeps its own distance prior); ``None``: this checkpoint's policy builds them too; :data:`SHIPPED_SECTORS`:
        the shipped :data:`SECTOR_SHIPPED` when ``path`` is a shipped Case 2 checkpoint, else ``None``
    :raises ValueError: when a shipped checkpoint fails its SHA-256 check, ``path`` or ``sectors`` names no file
        (a folder, an empty name), the file is not a planner checkpoint, or ``device`` is not a device of this
        machine (each naming the argument and the value)
    """
    search_preset(search, 1)  # a bad name fails before the file is read
    if serve is not None and (isinstance(serve, bool) or not isinstance(serve, int) or serve < 1):
        raise ValueError(f"serve must be None or a positive integer, got {serve!r}")
    if n_devices is not None and (isinstance(n_devices, bool) or not isinstance(n_devices, int) or n_devices < 1):
        raise ValueError(f"n_devices must be None or a positive integer, got {n_devices!r}")
    device = torch_device(device)
    path = checkpoint_path(path, "path")
    if isinstance(sectors, str) and sectors == SHIPPED_SECTORS:
        shipped = {shipped_path(name).resolve() for name in SHIPPED}
        default = shipped_path(SECTOR_SHIPPED)
        sectors = default if path.resolve() in shipped and default.is_file() else None
    sector_path = None if sectors is None else checkpoint_path(sectors, "sectors")
    payload, digest = read_checkpoint_file(path)
    trained = trained_max_devices(payload, str(path))
    direct = max(trained, serve or 0)
    slots = None
    if n_devices is not None and n_devices > trained and direct > trained:
        slots = min(n_devices, direct)
    size = n_devices or trained
    mode, n_samples, n_starts = search_preset(search, size)
    polished = polish_count(size) if polish else 0
    planner = LearnedPlanner.from_payload(
        payload,
        mode,
        n_samples,
        n_starts,
        max_devices=slots,
        polish=polished,
        distance_bias=distance_bias,
        direct_devices=direct,
        source=str(path),
    ).to(device)
    record_source(planner.metadata, path, digest)
    if sector_path is not None:
        sector_payload, sector_digest = read_checkpoint_file(sector_path)
        planner.sector_planner = LearnedPlanner.from_payload(sector_payload, "greedy", source=str(sector_path)).to(
            device
        )
        record_source(planner.metadata, sector_path, sector_digest, "sector_checkpoint")
    return planner
