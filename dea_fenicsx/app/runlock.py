"""Exclusive lock of a run folder: one writing command at a time, readers never wait.

Every command that writes to a run folder (``optimize``, ``report``, ``sweep``, ``solve
--out``) holds ``DIR/.dea-fenicsx.lock`` while it runs: an ``flock`` on the file, which
records the holder's process id, host, command line and start time. A second writer is
refused at once (``RunFolderBusy``, exit status 2) with the holder named (the holder writes
its record just after its ``flock``: a writer refused in between waits for the record, up to
``RECORD_WAIT`` seconds, so that it never names an empty or a dead holder). The kernel
drops an ``flock`` when its process dies, also after ``kill -9``: a lock file found with
a holder recorded but no lock held is stale, and is taken over with a warning. Readers
(``solve --design DIR/levelset.npz``, a ``sweep voltage`` writing elsewhere) take no lock:
every result file is replaced atomically, so they read a complete file.

Under MPI rank 0 takes the lock and broadcasts the outcome; the other ranks only follow.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import socket
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from mpi4py import MPI

log = logging.getLogger(__name__)

LOCK_FILE = ".dea-fenicsx.lock"
# seconds a refused writer waits for the holder's record (written just after its flock)
RECORD_WAIT = 2.0

# folder -> (descriptor of its lock file, nesting depth): ``optimize`` holds its folder and
# ``optimize_case`` takes it again, ``sweep area`` holds its folder and each run's
_held: dict[Path, list[int]] = {}


class RunFolderBusy(RuntimeError):
    """Another process holds the lock of the run folder (the message names it)."""


def _holder(fd: int) -> dict:
    """The holder recorded in a lock file ({} when empty or unreadable)."""
    try:
        return json.loads(os.pread(fd, 4096, 0).decode() or "{}")
    except (OSError, ValueError):
        return {}


def _alive(holder: dict) -> bool:
    """Whether ``holder`` names a process that may hold the lock now: one that runs on this
    host, or any process on another host (which cannot be checked from here)."""
    pid = holder.get("pid")
    if not isinstance(pid, int):
        return False
    if holder.get("host") != socket.gethostname():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _current_holder(fd: int) -> dict:
    """The holder of a lock that is held, waiting up to ``RECORD_WAIT`` seconds for it.

    The holder writes its record just after its ``flock`` succeeds: a reader between the two
    finds the file empty, half written, or still naming the previous, dead holder. The
    record is ready once it names a live process.
    """
    deadline = time.monotonic() + RECORD_WAIT
    while True:
        holder = _holder(fd)
        if _alive(holder) or time.monotonic() > deadline:
            return holder
        time.sleep(0.005)


def _describe(holder: dict) -> str:
    pid = holder.get("pid", "?")
    host = holder.get("host")
    where = f" on {host}" if host and host != socket.gethostname() else ""
    return (
        f"process {pid}{where} ({holder.get('command', 'unknown command')}, since "
        f"{holder.get('started', '?')})"
    )


def _command() -> str:
    from dea_fenicsx.base import logs

    return " ".join(logs._COMMAND or sys.argv)


def _acquire(folder: Path) -> None:
    """Take the lock of ``folder`` for this process (rank 0), or raise ``RunFolderBusy``."""
    key = folder.resolve()
    if key in _held:
        _held[key][1] += 1
        return
    path = folder / LOCK_FILE
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _current_holder(fd)
            os.close(fd)
            raise RunFolderBusy(
                f"run folder {folder} is in use by {_describe(holder)}: wait until it has "
                "finished, or write to another folder"
            ) from None
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        # the holder removed the file between our open and our flock: lock the new one
        os.close(fd)
    stale = _holder(fd)
    if stale.get("pid"):
        log.warning(
            "run folder %s: taking over the stale lock of %s, which has ended without "
            "releasing it (killed?)",
            folder,
            _describe(stale),
        )
    me = {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "command": _command(),
        "started": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(me) + "\n").encode(), 0)
    except OSError as err:
        os.close(fd)
        raise OSError(err.errno, f"cannot write {path} ({err.strerror})") from err
    _held[key] = [fd, 1]


def _release(folder: Path) -> None:
    key = folder.resolve()
    entry = _held[key]
    entry[1] -= 1
    if entry[1]:
        return
    del _held[key]
    # removed while still locked, so that a process that opens the path later gets a new
    # file (and one that opened the old one sees it was removed, see _acquire)
    with contextlib.suppress(FileNotFoundError):
        os.unlink(folder / LOCK_FILE)
    os.close(entry[0])


@contextlib.contextmanager
def hold(folder: str | os.PathLike, comm: MPI.Comm = MPI.COMM_WORLD) -> Iterator[Path]:
    """Hold the lock of a run folder (created if missing) for the ``with`` block.

    Collective. Re-entrant within a process.

    Raises:
        RunFolderBusy: another process holds it (on every rank).
        OSError: the folder or its lock file cannot be created (on every rank).
    """
    folder = Path(folder)
    failure: Exception | None = None
    if comm.rank == 0:
        try:
            folder.mkdir(parents=True, exist_ok=True)
            _acquire(folder)
        except (RunFolderBusy, OSError) as err:
            failure = err
    failure = comm.bcast(failure, root=0)
    if failure is not None:
        raise failure
    try:
        yield folder
    finally:
        if comm.rank == 0:
            _release(folder)


@contextlib.contextmanager
def logged(folder: str | os.PathLike | None, comm: MPI.Comm = MPI.COMM_WORLD) -> Iterator[None]:
    """An output folder of ``solve --out``: locked (``hold``) and its ``run.log`` begun for
    the ``with`` block, before the solves (their details go there); nothing for ``folder``
    None. Collective."""
    if folder is None:
        yield
        return
    from dea_fenicsx.base import logs

    with hold(folder, comm):
        logs.log_to(Path(folder), comm)
        yield
