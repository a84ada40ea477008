"""Where an experiment's units run: one scheduling core, two engines.

- ``fork`` (the default): forked processes on this machine, ``--workers`` at a time (or the calling process itself
  for one worker).
- ``ray``: one Ray task per unit, with its resource needs (one CPU; a GPU for a training unit set to run on CUDA), on
  a local Ray started on demand or an existing cluster (``--ray-address``, else ``$RAY_ADDRESS``, which Ray's own
  ``ray job submit`` sets; the console says which). Ray is the optional extra ``armait[cluster]``.

A cluster's address is probed (a TCP connection, :data:`RAY_PROBE_TIMEOUT_S`) before Ray is asked to join it: Ray
itself retries an address where nothing listens for ever. Ray's errors are translated into armait's flag names.

Both run the same loop (:func:`schedule`): start a unit once the units it needs are done and a worker is free, wait
for one to end, check it. The unit files decide what is left to run (:mod:`armait.experiments.framework`), so a
killed run restarted with the same command runs each missing unit once. A Ray task writes its unit's files into the
units folder itself: on a cluster that folder (``--out``) must be on a filesystem every node mounts at the same path,
and each task runs from the driver's working directory, so relative paths mean the same on every node.
"""

from __future__ import annotations

import json
import multiprocessing
import multiprocessing.connection
import os
import re
import socket
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from armait.outputs import write_json

#: The values of ``--engine``.
ENGINES = ("fork", "ray")
#: How to install the Ray engine, named by its error.
CLUSTER_EXTRA = 'pip install "armait[cluster]"'
#: The environment variable that names a Ray cluster to join when ``--ray-address`` is absent (Ray's own).
RAY_ADDRESS_ENV = "RAY_ADDRESS"
#: Seconds the probe of a cluster's address waits for a TCP connection.
RAY_PROBE_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class Unit:
    """One resumable piece of work.

    :param path: the unit's JSON file, relative to the units folder (``train/mait-s0.json``)
    :param config: what the unit computes (JSON-able); a file holding another config is refused on resume
    :param run: computes the unit's result (JSON-able)
    :param estimate_s: rough wall time on the 2-core reference machine, for ``--dry-run`` and ``--paper-scale``
    :param outputs: further files the unit writes (relative to the units folder) before it returns; the unit counts as
        done only when they exist too
    :param needs: the paths of the units whose files this one reads (an evaluation needs its training unit); with
        several workers it starts only once they are done
    :param gpus: the GPUs the unit holds while it runs (Ray's ``num_gpus``; a training unit set to run on CUDA)
    """

    path: str
    config: dict[str, Any]
    run: Callable[[], dict[str, Any]]
    estimate_s: float
    outputs: tuple[str, ...] = ()
    needs: tuple[str, ...] = ()
    gpus: float = 0.0

    def done(self, folder: Path) -> bool:
        """Whether the unit's result file and every output are in ``folder``."""
        return all((folder / name).is_file() for name in (self.path, *self.outputs))


def run_unit(unit: Unit, config: Any, folder: Path) -> float:
    """Compute one unit and write its result file; return its wall time.

    :param unit: the unit
    :param config: its configuration as JSON reads it back
    :param folder: where the unit files live
    """
    start = time.perf_counter()
    result = unit.run()
    wall_s = round(time.perf_counter() - start, 2)
    write_json(folder / unit.path, {"config": config, "result": result, "wall_s": wall_s})
    return wall_s


class Launcher(Protocol):
    """Starts units somewhere and reports when they end (the part of an engine :func:`schedule` does not own)."""

    def start(self, unit: Unit, config: Any, folder: Path) -> Any:
        """Start computing ``unit`` (:func:`run_unit`); return a handle to it."""

    def wait(self, handles: Sequence[Any]) -> list[Any]:
        """Block until at least one of ``handles`` has ended; return those that have."""

    def failure(self, handle: Any) -> str | None:
        """Why an ended unit failed, or ``None`` when it succeeded."""

    def stop(self, handles: Sequence[Any]) -> None:
        """End the units still running (an interrupt, or another unit's failure)."""

    def close(self) -> None:
        """Release what the launcher started."""

    def describe(self) -> dict[str, Any]:
        """What ran the units, for the summary (``name``: the engine)."""


def schedule(
    units: Sequence[Unit], configs: Sequence[Any], folder: Path, workers: int, launcher: Launcher, log: Callable
) -> None:
    """Run ``units`` through ``launcher``, up to ``workers`` at once, in order, each once the units it needs are done.

    A failed unit, or an interrupt, stops the others; each resumes from its last saved chunk when the command runs
    again.

    :raises RuntimeError: naming the unit that failed, or one whose result file is missing once it ended
    """
    waiting = list(range(len(units)))
    running: list[tuple[int, Any]] = []
    finished = 0
    by_path = {unit.path: unit for unit in units}
    try:
        while waiting or running:
            for k in list(waiting):
                if len(running) == workers:
                    break
                if all(by_path[need].done(folder) for need in units[k].needs if need in by_path):
                    running.append((k, launcher.start(units[k], configs[k], folder)))
                    waiting.remove(k)
            if not running:
                raise RuntimeError(f"unit {units[waiting[0]].path} needs units that finished without their files")
            ended = launcher.wait([handle for _, handle in running])
            for k, handle in [(k, handle) for k, handle in running if any(handle is e for e in ended)]:
                running.remove((k, handle))
                reason = launcher.failure(handle)
                if reason is not None:
                    raise RuntimeError(f"unit {units[k].path} failed ({reason})")
                if not units[k].done(folder):
                    raise RuntimeError(
                        f"unit {units[k].path} ended without its files in {folder}: with Ray on several nodes the "
                        "units folder must be on a filesystem every node shares (docs/cluster.md)"
                    )
                finished += 1
                wall_s = json.loads((folder / units[k].path).read_text())["wall_s"]
                log(f"[{finished}/{len(units)} to run] {units[k].path}: {wall_s:.1f} s")
    finally:
        launcher.stop([handle for _, handle in running])


# ---------------------------------------------------------------------------------------------------- fork
def fork_description() -> dict[str, Any]:
    """The fork engine as a summary records it."""
    return {"name": "fork", "cpus": os.cpu_count()}


class InProcessLauncher:
    """One unit at a time in this process (the fork engine with one worker): nothing to start, and a unit's error
    surfaces with its own traceback."""

    def start(self, unit: Unit, config: Any, folder: Path) -> Any:
        run_unit(unit, config, folder)
        return unit

    def wait(self, handles: Sequence[Any]) -> list[Any]:
        return list(handles)

    def failure(self, handle: Any) -> str | None:
        return None

    def stop(self, handles: Sequence[Any]) -> None:
        pass  # nothing runs beside the caller

    def close(self) -> None:
        pass

    def describe(self) -> dict[str, Any]:
        return fork_description()


def is_running(pid: int) -> bool:
    """Whether process ``pid`` of this machine still runs (a zombie waiting for its parent has ended)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False
    except OSError:  # no /proc (macOS)
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True


#: The drivers this process already watches (a Ray worker runs many units of one command).
WATCHED: set[int] = set()


def exit_with(driver: int) -> None:
    """End this worker process as soon as the command that started its unit (``driver``) has ended: a killed command
    must not leave a unit running that a restarted one would start a second time."""
    if driver in WATCHED:
        return
    WATCHED.add(driver)

    def watch() -> None:
        while is_running(driver):
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def work_in_child(unit: Unit, config: Any, folder: Path, parent: int) -> None:
    """A forked worker's body: :func:`run_unit`, ending with its parent. A worker stopped by Ctrl-C or by the parent
    (:meth:`ForkLauncher.stop` sends SIGTERM, which the forked handler of :func:`armait.resumable.stop_signals`
    raises as :class:`armait.resumable.Terminated`) has cleaned up its temporary files by the time the stop reaches
    this frame; it exits with the signal's status, without the traceback multiprocessing would print."""
    from armait.resumable import stop_status  # lazy: keeps gymnasium (imported there) out of armait --help

    exit_with(parent)
    try:
        run_unit(unit, config, folder)
    except KeyboardInterrupt as stop:
        raise SystemExit(stop_status(stop)) from None


class ForkLauncher:
    """Each unit in a forked process of this machine.

    Fork, not spawn: a unit's ``run`` is a closure over the experiment's settings.
    """

    def __init__(self) -> None:
        self.context = multiprocessing.get_context("fork")

    def start(self, unit: Unit, config: Any, folder: Path) -> Any:
        process = self.context.Process(target=work_in_child, args=(unit, config, folder, os.getpid()), name=unit.path)
        process.start()
        return process

    def wait(self, handles: Sequence[Any]) -> list[Any]:
        multiprocessing.connection.wait([process.sentinel for process in handles])
        return [process for process in handles if not process.is_alive()]

    def failure(self, handle: Any) -> str | None:
        handle.join()
        return None if handle.exitcode == 0 else f"its process exited with code {handle.exitcode}"

    def stop(self, handles: Sequence[Any]) -> None:
        for process in handles:
            process.terminate()
            process.join()

    def close(self) -> None:
        pass  # every process has been joined by then

    def describe(self) -> dict[str, Any]:
        return fork_description()


# ---------------------------------------------------------------------------------------------------- ray
def import_ray() -> Any:
    """The ``ray`` module.

    :raises ValueError: naming the extra that installs it, when it is not installed
    """
    try:  # here, not above: Ray is the optional extra armait[cluster]
        import ray
    except ImportError as error:
        raise ValueError(f"--engine ray needs Ray, which is not installed: {CLUSTER_EXTRA}") from error
    return ray


def ray_unit(unit: Unit, config: Any, folder: str, driver: tuple[str, int, str], threads: int) -> float:
    """A Ray task's body: :func:`run_unit` from the driver's working directory with the driver's torch threads (the
    numbers then equal those of the fork engine; Ray reuses its worker processes, so both are set every time).

    :param driver: the driver's host name, process id and working directory. On the driver's own machine the worker
        ends with the driver: Ray ends a dead driver's tasks too, but only about ten seconds later, long enough for
        a restarted command to start the same unit again.
    """
    import torch as th  # here, not above: torch takes seconds, and armait --help imports this module

    host, pid, cwd = driver
    if host == socket.gethostname():
        exit_with(pid)
    os.chdir(cwd)
    th.set_num_threads(threads)
    return run_unit(unit, config, Path(folder))


def ray_address(flag: str | None) -> tuple[str | None, str]:
    """The Ray cluster to join and what named it: ``--ray-address``, else ``$RAY_ADDRESS`` when set and not empty.

    :param flag: the ``--ray-address`` value, or ``None``
    :return: the address (``None``: a local Ray of this command) and its source (``--ray-address``, ``RAY_ADDRESS``
        or ``""``)
    """
    if flag is not None:
        return flag, "--ray-address"
    value = os.environ.get(RAY_ADDRESS_ENV, "").strip()
    return (value, RAY_ADDRESS_ENV) if value else (None, "")


def _without_source(source: str) -> str:
    return "unset RAY_ADDRESS" if source == RAY_ADDRESS_ENV else "leave --ray-address out"


def armait_advice(message: str) -> str:
    """Ray's message with its advice in armait's terms: Ray's ``--address`` flag is armait's ``--ray-address``."""
    return re.sub(r"(?:the )?`?--address`? flag", "armait's `--ray-address` flag", message)


def probe_ray_address(address: str, source: str = "--ray-address", timeout_s: float = RAY_PROBE_TIMEOUT_S) -> None:
    """Refuse, within ``timeout_s``, a cluster address where nothing answers a TCP connection.

    ``auto`` is resolved first (the cluster ``ray start`` recorded on this machine); ``local`` and an ``auto`` that
    finds nothing are left to Ray, which answers them at once.

    :param address: ``host:port``, ``ray://host:port`` (Ray Client), ``auto`` or ``local``
    :param source: what named the address, for the message
    :param timeout_s: seconds to wait for the connection
    :raises ValueError: naming the source, the address and what to do
    """
    target = address
    if address == "auto":
        # Ray's own lookup (private, hence guarded; Ray is optional): the address `ray start` recorded, or a running GCS
        try:
            from ray._private.services import canonicalize_bootstrap_address

            target = canonicalize_bootstrap_address("auto") or ""
        except Exception:  # noqa: BLE001 - nothing found (or another Ray): ray.init says so itself, at once
            return
    if target in ("", "local"):
        return
    host_port = (target.split("://", 1)[1] if "://" in target else target).split("/", 1)[0]
    if target.startswith("ray://") and not host_port.rpartition(":")[2].isdigit():
        host_port += ":10001"  # Ray Client's default port
    host, colon, port = host_port.rpartition(":")
    host = host.strip("[]")  # an IPv6 literal
    if not colon or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(
            f"{source} {address!r} is not a Ray cluster's address: give host:port, as `ray start --head` prints it"
        )
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as error:
        reason = f"no answer in {timeout_s:g} s" if isinstance(error, TimeoutError) else (error.strerror or str(error))
        start = "ray start --head" + ("" if target.startswith("ray://") else f" --port {port}")
        raise ValueError(
            f"{source} {address!r}: no Ray cluster answers at {host}:{port} ({reason}). Start one there (`{start}`), "
            f"or {_without_source(source)} for a local Ray of --workers CPUs"
        ) from None


class RayLauncher:
    """Each unit a Ray task. Ray is started here (local, ``workers`` CPUs) unless ``address`` (or ``$RAY_ADDRESS``,
    announced on stderr) names a cluster to join or this process already runs one; :meth:`close` stops only a Ray
    this launcher started. A local Ray is always a new one, never a cluster ``ray start`` left running here.

    :param address: a running cluster's address (``ray start --head`` prints it; ``auto`` finds a local one), or
        ``None`` for ``$RAY_ADDRESS``, else a local Ray of this process
    :param workers: the CPUs of a local Ray, so that as many units run at once as the fork engine would run
    :raises ValueError: naming the address and its source when no cluster answers there, or Ray cannot join it
    """

    def __init__(self, address: str | None, workers: int) -> None:
        ray = self.ray = import_ray()
        self.address, self.source = ray_address(address)
        self.started = not ray.is_initialized()
        if self.started:
            options: dict[str, Any] = {"include_dashboard": False, "logging_level": "WARNING"}
            if self.address is None:
                # "local": Ray would otherwise join a cluster that `ray start` recorded on this machine
                ray.init(address="local", num_cpus=workers, **options)
            else:
                self._join(self.address, options)
        import torch as th  # here, not above: torch takes seconds, and armait --help imports this module

        self.threads = th.get_num_threads()
        # A task whose worker dies is not retried: the command reports the unit, and a rerun resumes it.
        self.task = ray.remote(max_retries=0)(ray_unit)

    def _join(self, address: str, options: dict[str, Any]) -> None:
        if self.source == RAY_ADDRESS_ENV:
            print(
                f"--engine ray: joining the Ray cluster at {address} that {RAY_ADDRESS_ENV} names (unset it for a "
                "local Ray of --workers CPUs)",
                file=sys.stderr,
            )
        probe_ray_address(address, self.source)
        try:
            self.ray.init(address=address, **options)
        except Exception as error:  # noqa: BLE001 - whatever Ray raises, the address could not be joined
            message = " ".join(str(error).split()) or type(error).__name__
            raise ValueError(
                f"{self.source} {address!r}: cannot join the Ray cluster: {armait_advice(message)}"
            ) from None

    def start(self, unit: Unit, config: Any, folder: Path) -> Any:
        options = {"num_cpus": 1, "num_gpus": unit.gpus, "name": unit.path}
        driver = (socket.gethostname(), os.getpid(), os.getcwd())
        return self.task.options(**options).remote(unit, config, str(folder), driver, self.threads)

    def wait(self, handles: Sequence[Any]) -> list[Any]:
        ended, _ = self.ray.wait(list(handles), num_returns=1)
        return ended

    def failure(self, handle: Any) -> str | None:
        try:
            self.ray.get(handle)
        except self.ray.exceptions.RayError as error:
            cause = getattr(error, "cause", None) or error
            return f"its Ray task raised {type(cause).__name__}: {str(cause).strip().splitlines()[-1]}"
        return None

    def stop(self, handles: Sequence[Any]) -> None:
        for handle in handles:
            self.ray.cancel(handle, force=True)

    def close(self) -> None:
        if self.started:
            self.ray.shutdown()

    def describe(self) -> dict[str, Any]:
        resources = self.ray.cluster_resources()
        return {
            "name": "ray",
            "address": self.address or "local",
            "ray_version": self.ray.__version__,
            "nodes": len(self.ray.nodes()),
            "cpus": resources.get("CPU", 0.0),
            "gpus": resources.get("GPU", 0.0),
        }


def open_launcher(engine: str, workers: int, ray_address: str | None = None) -> Launcher:
    """The launcher of ``engine`` (:data:`ENGINES`).

    :param engine: ``fork`` or ``ray``
    :param workers: units run at once (one with ``fork``: in this process; a local Ray gets as many CPUs)
    :param ray_address: the Ray cluster to join (``ray`` only)
    :raises ValueError: for another engine, an address without Ray, workers below 1, or Ray not installed
    """
    if engine not in ENGINES:
        raise ValueError(f"--engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if engine == "fork":
        if ray_address is not None:
            raise ValueError(f"--ray-address {ray_address!r} needs --engine ray")
        return InProcessLauncher() if workers == 1 else ForkLauncher()
    return RayLauncher(ray_address, workers)
