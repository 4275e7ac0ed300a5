"""Logging of the command line tool: console verbosity and ``run.log`` in the run folder.

Only rank 0 logs under MPI. Console levels: ``--quiet`` warnings and errors only, default
information, ``--verbose`` debug details (every file written, timings). The log file gets
everything from debug up, with time stamps.
"""

from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

from mpi4py import MPI

LOGGER = "dea_fenicsx"
LOG_FILE = "run.log"
_FORMAT_FILE = "%(asctime)s %(levelname)-7s %(name)s: %(message)s"
_COMMAND: list[str] | None = None  # the command line of this session (set by configure)


def _loggers() -> list[logging.Logger]:
    return [logging.getLogger(LOGGER), logging.getLogger("py.warnings")]


def configure(
    verbose: bool = False,
    quiet: bool = False,
    comm: MPI.Comm = MPI.COMM_WORLD,
    argv: list[str] | None = None,
) -> None:
    """Console handler on rank 0 (stderr); nothing is logged on the other ranks.

    ``argv`` (the arguments after ``dea-fenicsx``) is recorded at the top of ``run.log``.
    """
    global _COMMAND
    _COMMAND = ["dea-fenicsx", *argv] if argv is not None else None
    level = logging.WARNING if quiet else (logging.DEBUG if verbose else logging.INFO)
    logging.captureWarnings(True)
    for logger in _loggers():
        for h in list(logger.handlers):
            if getattr(h, "_dea_console", False):
                logger.removeHandler(h)
        logger.propagate = False
        if comm.rank != 0:
            logger.setLevel(logging.CRITICAL + 1)
            continue
        logger.setLevel(logging.DEBUG)
        handler = logging.StreamHandler(sys.stderr)
        handler.setLevel(level)
        handler.setFormatter(logging.Formatter("%(message)s"))
        handler._dea_console = True
        logger.addHandler(handler)


def log_to(folder: Path, comm: MPI.Comm = MPI.COMM_WORLD, argv: list[str] | None = None) -> Path:
    """Append the log to ``folder/run.log`` (rank 0 creates the folder); returns the path.

    The first line of each session records the command line and the number of processes.
    """
    path = Path(folder) / LOG_FILE
    if comm.rank != 0:
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    for logger in _loggers():
        for h in list(logger.handlers):
            if getattr(h, "_dea_file", False):
                logger.removeHandler(h)
                h.close()
        handler = logging.FileHandler(path, encoding="utf-8")
        handler.setLevel(logging.DEBUG)
        handler.setFormatter(logging.Formatter(_FORMAT_FILE))
        handler._dea_file = True
        logger.addHandler(handler)
        logger.setLevel(logging.DEBUG)
    from dea_fenicsx import __version__

    cmd = " ".join(argv if argv is not None else (_COMMAND or sys.argv))
    logging.getLogger(LOGGER).debug(
        "dea-fenicsx %s, %d process(es), %s: %s",
        __version__,
        comm.size,
        time.strftime("%Y-%m-%d %H:%M:%S"),
        cmd,
    )
    return path


def close_file() -> None:
    """Detach and close the ``run.log`` handlers (tests, repeated in-process runs)."""
    for logger in _loggers():
        for h in list(logger.handlers):
            if getattr(h, "_dea_file", False):
                logger.removeHandler(h)
                h.close()
