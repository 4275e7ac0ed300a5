"""The fast path: custom linear algebra of the degree 1 tangent, and its switch.

Modules: ``clib`` (builds and loads the C helpers of ``csrc/`` with cffi), ``backend``
(``solver.backend``: the fast path or DOLFINx/PETSc only), ``assembly`` (C cell loops,
coordinate-list assembly), ``tangent`` (the tangent matrix and vector assembly on either
backend), ``condensation`` (exact elimination of lambda3), ``schur`` (the subdomain
CHOLMOD Schur solver on several ranks).

Imports: DOLFINx/PETSc, cffi and ``dea_fenicsx.base`` only; nothing here knows the config,
the state or the level set. The submodules are imported on their own (no re-exports), so
that importing one does not build the C helpers.
"""
