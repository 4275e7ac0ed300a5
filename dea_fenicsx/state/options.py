"""Solver defaults of the state: the PETSc options of the Newton solver and of the linear
solver of each backend, and the JIT options of the forms.
"""

from __future__ import annotations

from mpi4py import MPI
from petsc4py import PETSc

from dea_fenicsx.config import Config
from dea_fenicsx.linalg import schur
from dea_fenicsx.linalg.backend import resolve as resolve_backend

DEFAULT_PETSC_OPTIONS = {
    "snes_type": "newtonls",
    # critical-point line search: the residual is the gradient of the Gibbs energy, and the
    # residual-norm merit of "bt" stalls on the stiff volumetric term of free membranes
    "snes_linesearch_type": "cp",
    "snes_rtol": 1e-10,
    # residual (N) at which the objective is converged to ~1e-10 relative; below ~1e-10 the
    # energy line search ends at the initial point (dot(F, Y) at round-off) after a wasted
    # tangent assembly and factorisation, so a tighter default only costs
    "snes_atol": 1e-9,
    "snes_stol": 1e-12,
    "snes_max_it": 25,
    "ksp_type": "preonly",
    # LU: any tangent; the condensed solve of degree 1 has faster defaults (below)
    "pc_type": "lu",
    "pc_factor_mat_solver_type": "mumps",
}

# Linear solver of the condensed (degree 1) tangent, which is the Hessian of the Gibbs energy,
# hence symmetric, and positive definite at every stable equilibrium:
# - one rank: CHOLMOD's Cholesky factorisation factorises as fast as MUMPS and
#   back-substitutes faster, which every chord step, predictor and preconditioned adjoint
#   iteration pays;
# - several ranks: CHOLMOD in each rank's subdomain and a dense interface Schur complement
#   (``schur.SubdomainCholesky``), faster than MUMPS LDL^T on 2 ranks.
# (The measurements: docs/decisions.md.)
# A Newton iterate can have an indefinite tangent (slack regions of a new design) or a
# factorisation can fail: that one factorisation is then made by MUMPS LU
# (``CondensedPC._factorise``).
SERIAL_SOLVER = {
    "pc_type": "cholesky",
    "pc_factor_mat_solver_type": "cholmod",
    # keep the best of CHOLMOD's AMD, METIS and nested-dissection orderings (chosen once per
    # run, in the symbolic analysis): its default keeps AMD's unless that fills badly, and
    # the METIS ordering halves the numeric factorisations on fine meshes
    "mat_cholmod_nmethods": 3,
}
# CHOLMOD's numeric factorisation on one rank: simplicial (column by column) below this many
# condensed unknowns, supernodal (dense BLAS blocks) above. CHOLMOD's own switch (supernodal
# from 40 flops per nonzero of L) takes supernodal already at 40 x 40, where simplicial
# factorises 2 x and back-substitutes 1.8 x faster; the two are level at 120-140 and
# supernodal wins at 160 x 160 (103 042 unknowns) by 1.3 x (docs/performance.md).
SIMPLICIAL_BELOW = 90_000
# LL', as the supernodal factorisation is: CHOLMOD's simplicial default is LDL', which takes
# an indefinite tangent without complaint, where LL' refuses it (``CondensedPC._factorise``
# then factorises it by MUMPS LU)
SIMPLICIAL_LL = {
    "mat_cholmod_factor": "simplicial",
    "mat_cholmod_final_asis": "false",
    "mat_cholmod_final_ll": "true",
}
PARALLEL_SOLVER = {"pc_type": "python", "pc_python_type": schur.PYTHON_TYPE}
# More than two ranks: the subdomain Schur solver's interface is every row coupled to a
# higher rank, and its dense Schur complement grows with the number of ranks; MUMPS's
# distributed factorisation of the condensed tangent does not have that wall.
DISTRIBUTED_SOLVER = {"pc_type": "cholesky", "pc_factor_mat_solver_type": "mumps"}
# Linear solver of the degree 1 tangent on the petsc backend (``solver.backend``): PETSc's
# own elimination of lambda3. Field "lambda3" (one per cell, coupled to no other lambda3:
# its block D is diagonal) first, so that the Schur complement is the displacements'; with
# D diagonal, ``selfp``'s S_p = K_uu - K_ul diag(D)^-1 K_lu is that Schur complement exactly,
# Jacobi is D's exact inverse, and the full factorisation with one application of the
# factorised S_p (preonly) is an exact solve, as ``CondensedPC``'s. MUMPS factorises S_p by
# LDL^T, so that the indefinite tangent of a Newton iterate off the stable branch still
# factorises (PETSc's CHOLMOD would raise; ``CondensedPC`` falls back to MUMPS LU for it).
FIELDSPLIT_SOLVER = {
    "ksp_type": "preonly",
    "pc_type": "fieldsplit",
    "pc_fieldsplit_type": "schur",
    "pc_fieldsplit_schur_fact_type": "full",
    "pc_fieldsplit_schur_precondition": "selfp",
    "fieldsplit_lambda3_ksp_type": "preonly",
    "fieldsplit_lambda3_pc_type": "jacobi",
    "fieldsplit_u_ksp_type": "preonly",
    "fieldsplit_u_pc_type": "cholesky",
    "fieldsplit_u_pc_factor_mat_solver_type": "mumps",
}


def default_petsc_options(
    comm: MPI.Comm, cfg: Config, backend: str | None = None, unknowns: int | None = None
) -> dict:
    """The solver defaults for a run: ``DEFAULT_PETSC_OPTIONS``, with ``SERIAL_SOLVER`` (one
    rank), ``PARALLEL_SOLVER`` (two) or ``DISTRIBUTED_SOLVER`` (more) for the condensed
    solve on the fast backend,
    ``FIELDSPLIT_SOLVER`` on the petsc backend, unless the config or the command line
    chooses the linear solver. ``backend``: ``"fast"`` or ``"petsc"`` (default: resolved
    from ``cfg.backend``, collectively). ``unknowns``: the condensed system's size (the
    displacement dofs): below ``SIMPLICIAL_BELOW`` CHOLMOD factorises simplicially, else
    (and without it) CHOLMOD chooses."""
    backend = resolve_backend(cfg.backend, comm) if backend is None else backend
    defaults = dict(DEFAULT_PETSC_OPTIONS)
    opts = PETSc.Options()
    chosen = any(
        key in cfg.petsc_options or opts.hasName(cfg.petsc_prefix + key)
        for key in ("pc_type", "pc_factor_mat_solver_type")
    )
    condense = cfg.strategies["condense"]
    if cfg.degree == 1 and condense and not chosen and backend == "petsc":
        defaults.update(FIELDSPLIT_SOLVER)
    elif cfg.degree == 1 and condense and not chosen:
        serial = comm.size == 1 and PETSc.Sys.hasExternalPackage("suitesparse")
        if serial:
            defaults.update(SERIAL_SOLVER)
            if unknowns is not None and unknowns < SIMPLICIAL_BELOW:
                defaults.update(SIMPLICIAL_LL)
        else:
            defaults.update(PARALLEL_SOLVER if comm.size == 2 else DISTRIBUTED_SOLVER)
    return defaults


# C flags of the generated kernels: -fno-math-errno lets the compiler share the many identical
# pow() calls of the UFL tangent (J^(-2/3), ...), which makes the Jacobian kernel about a third
# faster with bit-identical results (pow has no side effect left to keep).
JIT_OPTIONS = {"cffi_extra_compile_args": ["-O2", "-g0", "-fno-math-errno"]}
