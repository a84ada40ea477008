"""Issue 39 item 3: one writer per output folder (:mod:`armait.locks`), and the output folders' minor faults."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import pytest

from armait.cli import main
from armait.locks import LOCK_NAME, FolderBusy, folder_lock
from armait.outputs import foreign_entries, refuse_foreign, write_manifest

MISSION = (
    "Dispatch 4 UAVs to collect data from 20 IoT devices in a 1000 x 1000 m area, 150 MB storage per UAV, "
    "2550 mAh battery, minimising total energy consumption"
)


def error_line(capsys: pytest.CaptureFixture[str], command: str) -> str:
    """The one stderr line of a refused ``armait <command>``."""
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if not line.startswith("Loading weights")]
    assert len(lines) == 1 and lines[0].startswith(f"armait {command}: error: "), err
    assert "Traceback" not in err and "unexpected" not in err, err
    return lines[0]


def test_a_second_lock_is_refused_naming_the_holder_and_taken_once_released(tmp_path: Path) -> None:
    out = tmp_path / "a" / "out"
    with folder_lock(out, "--out", command="armait first"):
        assert (out / LOCK_NAME).read_text().splitlines() == [str(os.getpid()), "armait first"]
        holder = rf"--out '{out}' is being written by another armait command \(pid {os.getpid()}, armait first\)"
        with pytest.raises(FolderBusy, match=holder):
            folder_lock(out, "--out").acquire()
        with folder_lock(tmp_path / "other", "--out"):  # advisory per folder: another folder is free
            pass
    assert not (tmp_path / "a").exists()  # released: the lock file and the empty folders it made are gone
    with folder_lock(out, "--out"):  # and taken again
        (out / "result.json").write_text("{}")
    assert sorted(p.name for p in out.iterdir()) == ["result.json"]  # a folder with output stays, lock-free


def test_a_waiting_writer_gets_the_folder_once_the_holder_is_done(tmp_path: Path) -> None:
    first = folder_lock(tmp_path, "--out").acquire()
    got: list[bool] = []

    def second() -> None:
        with folder_lock(tmp_path, "--out", wait=True) as lock:
            got.append(lock.held and (tmp_path / LOCK_NAME).read_text().startswith(str(os.getpid())))

    waiter = threading.Thread(target=second, daemon=True)
    waiter.start()
    first.release()
    waiter.join(timeout=60)
    assert got == [True]
    assert not (tmp_path / LOCK_NAME).exists()


HOLDER = textwrap.dedent(
    """
    import sys
    from armait.locks import folder_lock

    with folder_lock(sys.argv[1], "--out", command="armait reproduce table5"):
        print("locked", flush=True)
        sys.stdin.read()
    """
)


def test_a_lock_held_by_another_process_is_refused_by_pid_and_dies_with_it(tmp_path: Path) -> None:
    out = tmp_path / "rcc"
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(out)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline() == "locked\n"
        with pytest.raises(FolderBusy, match=rf"\(pid {holder.pid}, armait reproduce table5\); wait"):
            folder_lock(out, "--out").acquire()
    finally:
        holder.send_signal(signal.SIGKILL)  # a crashed holder: no release, its lock file stays
        holder.wait(timeout=60)
    assert (out / LOCK_NAME).exists()
    with folder_lock(out, "--out"):  # flock died with the process
        assert (out / LOCK_NAME).read_text().startswith(f"{os.getpid()}\n")


def test_the_lock_file_is_armaits_own(tmp_path: Path) -> None:
    (tmp_path / LOCK_NAME).write_text("12345\narmait run\n")  # a crashed holder's
    (tmp_path / "report.md").write_text("old")
    write_manifest(tmp_path, "run", ["report.md", LOCK_NAME])
    assert foreign_entries(tmp_path) == [] and foreign_entries(tmp_path, only=[LOCK_NAME]) == []
    refuse_foreign(tmp_path, "--out")  # --force is not refused because of it
    assert LOCK_NAME not in (tmp_path / ".armait-manifest.json").read_text()  # and never listed as an output


@pytest.mark.parametrize(
    ("command", "argv"),
    [
        ("train-planner", ["train-planner", "--recipe", "dc50-l6", "--out", "{out}", "--timesteps", "1"]),
        ("reproduce", ["reproduce", "table5", "--smoke", "--seeds", "0", "--out", "{out}"]),
        ("run", ["run", MISSION, "--out", "{out}", "--instances", "1"]),
        ("tune", ["tune", "--env", "armait/UavMec-v0", "--n-trials", "1", "-f", "{out}"]),
        ("plan", ["plan", MISSION, "-o", "{out}", "--non-interactive"]),
    ],
)
def test_a_second_writer_of_an_output_folder_is_refused_naming_the_pid(
    command: str, argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    with folder_lock(out, "--out", command="armait reproduce table5 --out out"):
        # before: both ran, and two trainings interleaved in one run folder
        assert main([a.format(out=out) for a in argv]) == 2
        line = error_line(capsys, command)
        assert f"is being written by another armait command (pid {os.getpid()}" in line and "--wait-lock" in line
        assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME]  # nothing of the holder's touched
    assert not out.exists()


def test_a_run_out_that_is_a_dangling_link_is_refused_first(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import armait.run

    (tmp_path / "out").symlink_to(tmp_path / "nowhere")
    monkeypatch.setattr(armait.run, "write_run", lambda *args: pytest.fail("the run started"))
    assert main(["run", MISSION, "--out", str(tmp_path / "out")]) == 2  # before: the run finished, then failed
    assert f"is a link to '{tmp_path / 'nowhere'}', which does not exist" in error_line(capsys, "run")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"] and (tmp_path / "out").is_symlink()


@pytest.mark.parametrize(
    ("command", "argv"),
    [
        ("reproduce", ["reproduce", "table5", "--smoke", "--seeds", "0", "--out", ""]),
        ("train-planner", ["train-planner", "--recipe", "dc50-l6", "--out", "", "--timesteps", "1"]),
    ],
)
def test_an_empty_out_is_refused(
    command: str, argv: list[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2  # before: written into the current folder
    assert "--out is empty: name a folder" in error_line(capsys, command)
    assert list(tmp_path.iterdir()) == []
