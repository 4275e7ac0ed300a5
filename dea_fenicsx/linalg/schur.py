"""Parallel direct solver: CHOLMOD on each rank's subdomain, a dense interface in between.

For a symmetric positive definite matrix ``A`` distributed by rows, the interface ``G`` is
the set of rows coupled to a row of a higher rank; without it, the rows ``I_r`` of the
ranks are uncoupled. Each rank factorises the principal submatrix (positive definite)

    M_r = [A_rr  A_rG]  =  P' L L' P,   L = [L_a   0 ]
          [A_Gr  A_GG]                      [L_b  L_c]

with CHOLMOD (METIS order of ``I_r``, ``G`` last, ``dea_fenicsx.linalg.clib``), so that
``L_c L_c' = S_r = A_GG - A_Gr A_rr^-1 A_rG``. The interface system

    S x_G = b_G - sum_r A_Gr A_rr^-1 b_r,   S = sum_r S_r - (p - 1) A_GG,

is dense (a few hundred rows per rank boundary) and factorised on every rank. A solve is a
forward substitution with ``L`` on each rank (``L_b z_r = -L_c y_G`` gives the right-hand
side), one reduction of ``|G|`` values, the dense solve, and a backward substitution with
``[z_r; L_c' x_G]``, which yields ``x_r = A_rr^-1 (b_r - A_rG x_G)``. Each rank thus works
on its half of the unknowns with the serial solver's sparse Cholesky, where MUMPS's
parallel back-substitution is 2-3 x slower than CHOLMOD's.

Used as the inner solver of the lambda3 condensation on several ranks (``PARALLEL_SOLVER``
in ``dea_fenicsx.state``) through PETSc's options: ``pc_type python`` with
``pc_python_type dea_fenicsx.linalg.schur.SubdomainCholesky``.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.csgraph
from mpi4py import MPI
from petsc4py import PETSc

from .assembly import seqaij_values
from .clib import ffi, library, pointer

__all__ = ["PYTHON_TYPE", "FactorisationError", "SubdomainCholesky"]

PYTHON_TYPE = "dea_fenicsx.linalg.schur.SubdomainCholesky"


class FactorisationError(RuntimeError):
    """A subdomain matrix was not positive definite (or CHOLMOD failed), on some rank."""


def _vertex_cover(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """A smallest set of rows that meets every coupling ``(left[k], right[k])`` between
    two ranks (König: from a maximum matching of the bipartite coupling graph), sorted.

    The interface's dense factorisation grows with its size cubed, and rank 0's coupled
    rows alone would be twice a smallest separator on the crossed mesh (the square
    centres beside the partition and the corners across it).
    """
    if left.size == 0:
        return np.zeros(0, dtype=np.int64)
    lefts, li = np.unique(left, return_inverse=True)
    rights, ri = np.unique(right, return_inverse=True)
    nl, nr = lefts.size, rights.size
    graph = scipy.sparse.csr_matrix((np.ones(li.size), (li, ri)), shape=(nl, nr))
    match = scipy.sparse.csgraph.maximum_bipartite_matching(graph, perm_type="row")
    # alternating paths from the unmatched left rows: left -> right by any coupling, right
    # -> left by the matching; nodes 0..nl-1 left, nl..nl+nr-1 right, nl+nr the source
    matched = np.flatnonzero(match >= 0)
    free = np.setdiff1d(np.arange(nl), match[matched])
    src = np.concatenate([li, nl + matched, np.full(free.size, nl + nr)])
    dst = np.concatenate([nl + ri, match[matched], free])
    walks = scipy.sparse.csr_matrix(
        (np.ones(src.size), (src, dst)), shape=(nl + nr + 1, nl + nr + 1)
    )
    reached = np.zeros(nl + nr + 1, dtype=bool)
    reached[scipy.sparse.csgraph.breadth_first_order(walks, nl + nr, return_predecessors=False)] = (
        True
    )
    return np.union1d(lefts[~reached[:nl]], rights[reached[nl : nl + nr]])


class SubdomainCholesky:
    """Python PC context: exact solve with ``A`` (SPD, AIJ) by subdomain factorisations.

    The analysis (interface, submatrix, ordering, symbolic factorisation) is made at the
    first set-up and kept while the operator is the same matrix; every set-up refactorises
    its values. A matrix that is not positive definite on some rank raises
    ``FactorisationError`` (on every rank) from ``setUp``.
    """

    def __init__(self) -> None:
        self._operator: tuple | None = None
        self._handle = None
        self._sub: list[PETSc.Mat] | None = None

    def setUp(self, pc) -> None:  # noqa: N802 - PETSc's name
        _, A = pc.getOperators()
        key = (A.handle, A.getSize())
        if key != self._operator:
            self._analyse(A)
            self._operator = key
        self._factorise(A)

    def _analyse(self, A: PETSc.Mat) -> None:
        comm = A.getComm().tompi4py()
        self.comm = comm
        lo, hi = A.getOwnershipRange()
        ranges = np.asarray(A.getOwnershipRanges())
        ai, aj, _ = A.getValuesCSR()
        rows = np.repeat(np.arange(hi - lo), np.diff(ai)) + lo
        owner = np.searchsorted(ranges, aj, side="right") - 1
        higher = owner > comm.rank  # the couplings to a higher rank's rows
        if comm.size == 2:
            pairs = comm.allgather((rows[higher], aj[higher]))
            gamma = _vertex_cover(*(np.concatenate(e) for e in zip(*pairs, strict=True)))
        else:
            gamma = np.concatenate(comm.allgather(np.unique(rows[higher])))
        gamma = gamma.astype(PETSc.IntType)
        mine = gamma[(gamma >= lo) & (gamma < hi)]  # this rank's interface rows
        interior = np.setdiff1d(np.arange(lo, hi), mine).astype(PETSc.IntType)
        local = np.union1d(interior, gamma).astype(PETSc.IntType)
        is_local = PETSc.IS().createGeneral(local, comm=PETSc.COMM_SELF)
        self._is = is_local
        self._sub = A.createSubMatrices(is_local, is_local)
        mi, mj, _ = self._sub[0].getValuesCSR()
        self.pos_interior = np.searchsorted(local, interior).astype(np.int64)
        self.pos_gamma = np.searchsorted(local, gamma).astype(np.int64)
        self.owned_interior = (interior - lo).astype(np.int64)
        self.owned_gamma = (mine - lo).astype(np.int64)
        self.mine_in_gamma = np.searchsorted(gamma, mine)
        self.n, self.g, self.ranks = local.size, gamma.size, comm.size
        order = np.concatenate([self.pos_interior, self.pos_gamma]).astype(np.int32)
        lib = library()
        self._handle = ffi.gc(lib.subdomain_create(), lib.subdomain_free)
        self._indptr = np.ascontiguousarray(mi, dtype=np.int32)
        self._indices = np.ascontiguousarray(mj, dtype=np.int32)
        failed = lib.subdomain_analyse(
            self._handle,
            self.n,
            pointer(self._indptr, "int32_t*"),
            pointer(self._indices, "int32_t*"),
            self.n - self.g,
            pointer(order, "int32_t*"),
        )
        if comm.allreduce(failed, op=MPI.MAX):
            raise RuntimeError("CHOLMOD could not analyse a subdomain matrix")
        # the entries of A_GG in the submatrix's values, and their place in the dense block
        in_gamma = np.full(self.n, -1, dtype=np.int64)
        in_gamma[self.pos_gamma] = np.arange(self.g)
        self._nnz = mj.size  # the submatrix's entries
        m_rows = np.repeat(np.arange(self.n), np.diff(mi))
        gg = (in_gamma[m_rows] >= 0) & (in_gamma[mj] >= 0)
        self._gg_entries = np.flatnonzero(gg)
        self._gg_flat = in_gamma[m_rows[gg]] * self.g + in_gamma[mj[gg]]
        self.lc = np.zeros((self.g, self.g))
        self._rhs, self._x = np.zeros(self.n), np.zeros(self.n)
        self._y = np.zeros(self.n)

    def _factorise(self, A: PETSc.Mat) -> None:
        self._sub = A.createSubMatrices(self._is, self._is, submats=self._sub)
        with seqaij_values(self._sub[0], self._nnz) as values:
            status = library().subdomain_factorise(
                self._handle, pointer(values, "double*"), pointer(self.lc, "double*")
            )
            a_gg = np.zeros(self.g * self.g)
            a_gg[self._gg_flat] = values[self._gg_entries]
        status = self.comm.allreduce(status, op=MPI.MAX)
        if status:
            reason = "not positive definite" if status == 1 else "CHOLMOD failed"
            raise FactorisationError(f"subdomain factorisation: {reason}")
        if self.g == 0:
            return
        # S = sum_r L_c L_c' - (p - 1) A_GG, upper triangle (dsyrk), reduced on every rank
        s = scipy.linalg.blas.dsyrk(1.0, self.lc)
        self.comm.Allreduce(MPI.IN_PLACE, s, op=MPI.SUM)
        s -= (self.ranks - 1) * a_gg.reshape(self.g, self.g)
        try:
            self.schur = scipy.linalg.cho_factor(
                s, lower=False, overwrite_a=True, check_finite=False
            )
            definite = True
        except np.linalg.LinAlgError:
            definite = False
        # the same sums everywhere, but the ranks decide together
        if not self.comm.allreduce(definite, op=MPI.LAND):
            raise FactorisationError("interface Schur complement: not positive definite")

    def apply(self, pc, b: PETSc.Vec, x: PETSc.Vec) -> None:
        lib = library()
        b_owned = b.getArray(readonly=True)
        rhs, y = self._rhs, self._y
        rhs[self.pos_interior] = b_owned[self.owned_interior]  # zero on the interface
        failed = lib.subdomain_forward(self._handle, pointer(rhs, "double*"), pointer(y, "double*"))
        x_owned = x.getArray()
        if self.g:
            n0 = self.n - self.g
            # -A_Gr A_rr^-1 b_r = L_c y_G, and this rank's share of b_G, summed over the ranks
            right = self.lc @ y[n0:]
            right[self.mine_in_gamma] += b_owned[self.owned_gamma]
            self.comm.Allreduce(MPI.IN_PLACE, right, op=MPI.SUM)
            x_gamma = scipy.linalg.cho_solve(self.schur, right, check_finite=False)
            y[n0:] = self.lc.T @ x_gamma
            x_owned[self.owned_gamma] = x_gamma[self.mine_in_gamma]
        failed |= lib.subdomain_backward(
            self._handle, pointer(y, "double*"), pointer(self._x, "double*")
        )
        x_owned[self.owned_interior] = self._x[self.pos_interior]
        if failed:
            x_owned[:] = np.nan

    def applyTranspose(self, pc, b: PETSc.Vec, x: PETSc.Vec) -> None:  # noqa: N802
        self.apply(pc, b, x)
