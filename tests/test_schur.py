"""The subdomain Cholesky solver of several ranks (``schur.SubdomainCholesky``)."""

import itertools

import numpy as np
import pytest
from conftest import loaded_state
from mpi4py import MPI
from petsc4py import PETSc

from dea_fenicsx.linalg.schur import (
    PYTHON_TYPE,
    FactorisationError,
    SubdomainCholesky,
    _vertex_cover,
)


def test_vertex_cover_is_smallest():
    """The interface meets every coupling between the ranks with the fewest rows: equal to
    a brute-force minimum on small random bipartite graphs (asymmetric ones: more left
    than right rows, isolated rows)."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        left = rng.integers(0, 7, size=12)
        right = 100 + rng.integers(0, 5, size=12)
        cover = _vertex_cover(left, right)
        assert np.all(np.isin(left, cover) | np.isin(right, cover))
        rows = np.union1d(left, right)
        smallest = next(
            k
            for k in range(rows.size + 1)
            for c in itertools.combinations(rows, k)
            if np.all(np.isin(left, c) | np.isin(right, c))
        )
        assert cover.size == smallest
    assert _vertex_cover(np.zeros(0, int), np.zeros(0, int)).size == 0


def _condensed_tangent(diagonal: str, n: int) -> PETSc.Mat:
    """The condensed displacement tangent (``CondensedPC``'s ``S``) of a loaded state."""
    return loaded_state(diagonal, n, seed=3).condensed.S.copy()


def _solver(A: PETSc.Mat, python: bool) -> PETSc.KSP:
    ksp = PETSc.KSP().create(A.getComm())
    ksp.setOperators(A)
    ksp.setType(PETSc.KSP.Type.PREONLY)
    pc = ksp.getPC()
    if python:
        pc.setType(PETSc.PC.Type.PYTHON)
        pc.setPythonType(PYTHON_TYPE)
    else:
        pc.setType(PETSc.PC.Type.LU)
        pc.setFactorSolverType("mumps")
    ksp.setUp()
    return ksp


@pytest.mark.mpi
@pytest.mark.parametrize("diagonal", ["crossed", "right"])
def test_subdomain_solve_is_exact(diagonal):
    """Against MUMPS on the same matrix (serial: no interface; 2 ranks: the interface
    separates the ranks' interiors), and after a change of values (refactorisation on the
    kept analysis)."""
    A = _condensed_tangent(diagonal, 12)
    comm = A.getComm().tompi4py()
    rng = np.random.default_rng(11 + comm.rank)
    b = A.createVecLeft()
    b.setArray(rng.standard_normal(b.getLocalSize()))
    ksp = _solver(A, python=True)
    ctx = ksp.getPC().getPythonContext()
    assert isinstance(ctx, SubdomainCholesky)
    assert (ctx.g > 0) == (comm.size > 1)
    # no coupling between two ranks' interiors
    lo, hi = A.getOwnershipRange()
    ai, aj, _ = A.getValuesCSR()
    rows = np.repeat(np.arange(lo, hi), np.diff(ai))
    gamma = np.zeros(A.getSize()[0], dtype=bool)
    gamma[comm.allreduce(list(lo + ctx.owned_gamma), op=MPI.SUM)] = True
    owner = np.searchsorted(A.getOwnershipRanges(), aj, side="right") - 1
    crossing = (owner != comm.rank) & ~gamma[rows] & ~gamma[aj]
    assert not comm.allreduce(bool(crossing.any()), op=MPI.LOR)
    for scale in (1.0, 1.7):
        if scale != 1.0:
            A.scale(scale)  # new values, same pattern: refactorised on the same analysis
            ksp.setOperators(A)
            ksp.setUp()
        x, ref = b.duplicate(), b.duplicate()
        ksp.solve(b, x)
        _solver(A, python=False).solve(b, ref)
        x.axpy(-1.0, ref)
        assert x.norm() <= 1e-10 * ref.norm()
    ksp.destroy()


def test_subdomain_factorisation_refuses_an_indefinite_matrix():
    """A matrix that is not positive definite raises from the set-up (the state then
    factorises that tangent with MUMPS, ``test_state``)."""
    A = PETSc.Mat().createAIJ([4, 4], nnz=4, comm=PETSc.COMM_SELF)
    for i in range(4):
        A.setValue(i, i, 1.0 if i else -1.0)
    A.assemble()
    ksp = PETSc.KSP().create(PETSc.COMM_SELF)
    ksp.setOperators(A)
    ksp.setType(PETSc.KSP.Type.PREONLY)
    ksp.getPC().setType(PETSc.PC.Type.PYTHON)
    ksp.getPC().setPythonType(PYTHON_TYPE)
    with pytest.raises(FactorisationError, match="not positive definite"):
        ksp.setUp()
    ksp.destroy()
