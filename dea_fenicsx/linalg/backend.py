"""Which linear-algebra path a state solve takes: ``solver.backend``.

- ``fast``: the C helpers of ``dea_fenicsx.linalg.clib`` (cell-loop assembly, the condensation of
  lambda3, the subdomain CHOLMOD Schur solver on several ranks);
- ``petsc``: DOLFINx's assemblers and PETSc's solvers only: lambda3 is eliminated by
  ``PCFIELDSPLIT`` (Schur complement, ``selfp``), and the displacement block is factorised
  by MUMPS through PETSc (``dea_fenicsx.state.FIELDSPLIT_SOLVER``);
- ``auto`` (default): ``fast`` when the C helpers build here, else ``petsc`` with one
  warning.

``DEA_FENICSX_NO_C=1`` in the environment makes the build fail (``clib.DISABLE_ENV``), so
that the fallback can be tried on a machine that has a compiler.
"""

from __future__ import annotations

import logging

from mpi4py import MPI

from dea_fenicsx.linalg import clib

__all__ = ["BACKENDS", "resolve"]

BACKENDS = ("auto", "fast", "petsc")
_warned = False


def resolve(requested: str, comm: MPI.Comm) -> str:
    """``"fast"`` or ``"petsc"``: the path of ``solver.backend = requested``. Collective:
    every rank takes the same path (``fast`` only if the C helpers load on all of them).

    Raises:
        clib.CBuildError: ``requested`` is ``"fast"`` and the C helpers cannot be built.
        ValueError: ``requested`` is not one of ``BACKENDS``.
    """
    global _warned
    if requested not in BACKENDS:
        raise ValueError(f"solver.backend must be one of {list(BACKENDS)}, not {requested!r}")
    if requested == "petsc":
        return "petsc"
    try:
        clib.library()
        why = ""
    except clib.CBuildError as err:
        why = str(err)
    why = next((w for w in comm.allgather(why) if w), "")
    if not why:
        return "fast"
    if requested == "fast":
        raise clib.CBuildError(
            f"solver.backend = 'fast' needs the C helpers, which cannot be built: {why} "
            "(solver.backend = 'petsc' or 'auto' runs without them)"
        )
    if not _warned:
        _warned = True
        logging.getLogger(__name__).warning(
            "the C helpers cannot be built (%s): solver.backend 'auto' runs on the slower "
            "'petsc' backend",
            why,
        )
    return "petsc"
