"""The sharp check of a finished design, which never loses the run it checks.

After an optimisation the design is solved again with a sharp electrode on a mesh that
conforms to its boundary (``optim.verify``). That check can fail where the optimisation did
not (gmsh refuses the contours, a solve diverges, a point search misses); the run is then
still written, with the smoothed values and the reason under ``conforming.error`` in
``result.json``, and the command exits 0 with a warning (docs/outputs.md).
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from mpi4py import MPI

from dea_fenicsx.state import SolverDivergedError


def checked(solve: Callable[[], dict], design: str, comm: MPI.Comm, of: str = "") -> dict:
    """``solve()`` (a conforming solve), or ``{"error": ...}`` with a warning when it raises
    (``failed``).

    The errors of a conforming solve are collective (gmsh's are broadcast from the rank that
    meshed, the point search and the solver reduce theirs), so every rank takes the same
    branch.
    """
    try:
        return solve()
    except Exception as err:  # noqa: BLE001 (the finished optimisation must be kept)
        return failed(err, design, comm, of)


def failed(err: Exception, design: str, comm: MPI.Comm, of: str = "") -> dict:
    """The record ``{"error": ...}`` of a sharp check that raised ``err``, with its warning
    (rank 0); ``of``: what of the design was solved (e.g. "its mask read back"), in the
    warning.

    A solver's divergence (``SolverDivergedError``; a sharp check's names the load case, the
    voltage and a limit point: ``verify.SharpSolveDivergedError``) is told by its message
    alone, without its type's name.
    """
    reason = str(err) if isinstance(err, SolverDivergedError) else f"{type(err).__name__}: {err}"
    error = f"conforming-mesh check failed: {reason}"
    if comm.rank == 0:
        logging.getLogger(__name__).warning(
            "warning: the sharp check of the %s design failed (%s%s); result.json keeps the "
            "smoothed values and the reason under 'conforming'",
            design,
            f"{of}, " if of else "",
            reason,
        )
    return {"error": error}
