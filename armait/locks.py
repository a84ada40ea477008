"""One writer per output folder: an advisory lock that every armait command writing a folder takes first.

The lock is ``fcntl.flock`` on :data:`LOCK_NAME` inside the folder, a file holding the holder's pid and command.
The kernel drops a ``flock`` with the last descriptor of the process that took it (and of the processes it forked,
which keep the folder busy while they work), so a crashed or killed holder never leaves the folder locked; the file
it leaves behind is only text. A second command is refused at once, naming the holder's pid, or waits for it
(``--wait-lock``). The lock is advisory: it keeps armait commands apart, not other programs.

The holder removes the file when it lets go, and the folders it made for the lock when they are still empty, so a
command that fails before writing anything leaves no trace. A waiter that was granted a lock on a removed (or
moved) file notices that the path no longer names the file it locked and tries again.
"""

from __future__ import annotations

import argparse
import errno
import fcntl
import os
import sys
import time
from pathlib import Path
from types import TracebackType

#: The lock file in a locked folder; armait's own, so never a foreign file (:func:`armait.outputs.foreign_entries`).
LOCK_NAME = ".armait.lock"

#: The option that asks a command to wait for the holder instead of being refused.
WAIT_OPTION = "--wait-lock"


class FolderBusy(ValueError):
    """The folder is locked by another armait command (a ``ValueError``: the command line's exit status 2)."""


def add_wait_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--wait-lock`` to a command's parser.

    :param parser: the command's parser.
    """
    parser.add_argument(
        WAIT_OPTION,
        action="store_true",
        help="when another armait command writes the output folder, wait for it to finish (default: refuse at once)",
    )


def _holder(path: Path) -> str:
    """Who holds the lock at ``path``, as its file says: ``pid N, command``, or ``an unknown pid`` while the holder
    has not written it yet (it writes it just after taking the lock)."""
    for _ in range(20):
        try:
            lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
        except OSError:
            lines = []
        if lines and lines[0].strip().isdigit():
            command = f", {lines[1].strip()}" if len(lines) > 1 and lines[1].strip() else ""
            return f"pid {lines[0].strip()}{command}"
        time.sleep(0.01)
    return "an unknown pid"


class FolderLock:
    """The advisory lock of one output folder, as a context manager (:func:`folder_lock`).

    :param folder: the folder; it is made (with its missing parents) when it does not exist.
    :param option: the option that named it (``--out``), for the messages.
    :param wait: wait for the holder to finish instead of raising :class:`FolderBusy`.
    :param command: what the lock file records beside the pid (default: this process's command line).
    """

    def __init__(self, folder: str | os.PathLike[str], option: str, wait: bool = False, command: str | None = None):
        self.folder = Path(folder)
        self.option = option
        self.wait = wait
        self.command = command if command is not None else " ".join(["armait", *sys.argv[1:]])[:500]
        self.path = self.folder / LOCK_NAME
        self._fd: int | None = None
        self._made: list[Path] = []  # the folders this lock made, deepest first

    @property
    def held(self) -> bool:
        """Whether this object holds the lock."""
        return self._fd is not None

    def acquire(self) -> FolderLock:
        """Take the lock.

        :return: ``self``.
        :raises FolderBusy: naming the folder and the holder's pid, when another command holds it and ``wait`` is
            false.
        :raises OSError: when the folder or its lock file cannot be made.
        """
        if self.held:
            raise RuntimeError(f"{self.path} is already locked by this object")
        missing = []
        for parent in [self.folder, *self.folder.absolute().parents]:
            if os.path.lexists(parent):
                break
            missing.append(parent)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._made = missing
        try:
            self._fd = self._lock()
        except BaseException:
            self._remove_made()
            raise
        record = f"{os.getpid()}\n{self.command}\n".encode()
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, record, 0)
        return self

    def _lock(self) -> int:
        """Open and ``flock`` the lock file until the path names the file locked (see the module docstring)."""
        said = False
        while True:
            try:
                # O_NOFOLLOW: a link planted as the lock file would lock (and later truncate) some other file
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o666)
            except FileNotFoundError:  # a holder that made the folder removed it as it let go: make it again
                self.folder.mkdir(parents=True, exist_ok=True)
                continue
            except OSError as error:
                if error.errno != errno.ELOOP:
                    raise
                raise ValueError(
                    f"{self.option} {str(self.folder)!r} holds {LOCK_NAME} as a link, which armait never makes: "
                    "remove it"
                ) from None
            try:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError as error:
                    if error.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                        raise
                    holder = _holder(self.path)
                    if not self.wait:
                        raise FolderBusy(
                            f"{self.option} {str(self.folder)!r} is being written by another armait command "
                            f"({holder}); wait for it to finish, pass {WAIT_OPTION} to wait for it, or choose "
                            f"another {self.option}"
                        ) from None
                    if not said:
                        print(f"waiting for {holder} to finish writing {str(self.folder)!r}", file=sys.stderr)
                        said = True
                    fcntl.flock(fd, fcntl.LOCK_EX)
                if self._names(fd):
                    return fd
            except BaseException:
                os.close(fd)
                raise
            os.close(fd)  # the holder removed or moved the file it locked: lock the one the path names now

    def _names(self, fd: int) -> bool:
        """Whether the lock file's path still names the file open as ``fd``."""
        try:
            named = os.stat(self.path, follow_symlinks=False)
        except FileNotFoundError:
            return False
        opened = os.fstat(fd)
        return (named.st_dev, named.st_ino) == (opened.st_dev, opened.st_ino)

    def release(self) -> None:
        """Let go: remove the lock file (while it is still the one locked), unlock, and remove the folders the lock
        made while they are empty. Nothing happens when the lock is not held."""
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        try:
            if self._names(fd):
                self.path.unlink()  # before unlocking: a waiter then sees a removed file and locks afresh
        except OSError:
            pass
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)
        self._remove_made()

    def _remove_made(self) -> None:
        for folder in self._made:
            try:
                folder.rmdir()
            except OSError:  # it holds something now (the command's output): it stays
                break
        self._made = []

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, traceback: TracebackType | None
    ) -> None:
        self.release()


def folder_lock(
    folder: str | os.PathLike[str], option: str, wait: bool = False, command: str | None = None
) -> FolderLock:
    """The advisory lock of ``folder`` (``with folder_lock(out, "--out"): ...``), see :class:`FolderLock`.

    :param folder: the output folder.
    :param option: the option that named it, for the messages.
    :param wait: wait for the holder instead of refusing.
    :param command: what the lock file records beside the pid.
    :return: the lock, not yet taken (``with`` takes it).
    """
    return FolderLock(folder, option, wait=wait, command=command)
