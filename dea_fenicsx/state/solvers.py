"""The solvers of the membrane state and their strategies: residual and tangent assembly,
SNES and KSP set-up from the options database, the linear predictor of a design change and
the warm-started solves (Newton, or chord steps accelerated by Anderson mixing:
``state.anderson``).
"""

from __future__ import annotations

import dolfinx
import dolfinx.fem.petsc
import numpy as np
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from dea_fenicsx.config import Config, OptionsAudit, petsc_files
from dea_fenicsx.linalg.condensation import CondensedPC
from dea_fenicsx.linalg.tangent import TangentMatrix, vector_assembler
from dea_fenicsx.state.anderson import anderson_steps
from dea_fenicsx.state.errors import SNES_REASONS
from dea_fenicsx.state.fields import StateFields
from dea_fenicsx.state.options import default_petsc_options


class StateSolver:
    """The tangent, the SNES (and a warm SNES sharing its KSP) and the strategies of the
    state's solves, on the fields and Dirichlet conditions of a ``MembraneState``."""

    def __init__(self, cfg: Config, fields: StateFields, bcs: list, backend: str) -> None:
        """Set up the tangent, the vectors and the solvers.

        Args:
            cfg: Validated configuration (``solver.petsc``, the ``[solver]`` strategies).
            fields: The state's spaces and forms.
            bcs: The Dirichlet conditions.
            backend: ``"fast"`` (the C helpers) or ``"petsc"``.
        """
        self.cfg = cfg
        self.fields = fields
        self.w = fields.w
        self.comm = fields.W.mesh.comm
        self.bcs = bcs
        self.backend = backend
        fast = backend == "fast"
        self.tangent = TangentMatrix(fields.jacobian_form, self.comm, fast=fast)
        self.A = self.tangent.mat
        # the residual by the C cell loop where it applies: DOLFINx's vector bit for bit
        self.residual_assembler = vector_assembler(fields.residual_form, fast)
        self.b = dolfinx.fem.petsc.create_vector(fields.residual_form)
        # scratch vectors: an iterate and a step (the Newton, chord or Anderson one)
        self.x = self.w.vector.copy()
        self.dw = self.w.vector.copy()
        # where the Jacobian in ``A`` (factorised by the KSP) was assembled
        self._x_jac = self.w.vector.copy()
        self._jac_design: np.ndarray | None = None
        self._jac_field = 0.0
        self.residual_assemblies = 0
        self.jacobian_assemblies = 0
        self.lagged_jacobians = 0
        self.total_snes_iterations = 0
        # |R| before the last predictor step (inf: none since the last warm solve)
        self.predicted_norm = np.inf
        self.snes = self._create_snes()

    def _bcs_hold(self, x: PETSc.Vec) -> bool:
        """Whether ``x`` has exactly the Dirichlet values (on every rank)."""
        gap = self.dw
        with gap.localForm() as local:
            local.set(0.0)
        dolfinx.fem.petsc.set_bc(gap, self.bcs, x, 1.0)  # g - x on the Dirichlet rows
        return gap.norm(PETSc.NormType.NORM_INFINITY) == 0.0

    def assemble_residual(self, snes, x: PETSc.Vec, b: PETSc.Vec) -> None:
        """The residual at ``x`` into ``b`` (SNES's function callback), with ``w = x``."""
        self.residual_assemblies += 1
        self.fields.sync_indicator()
        x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        x.copy(self.w.vector)
        self.w.vector.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        with b.localForm() as b_local:
            b_local.set(0.0)
            self.residual_assembler.vector(b_local.array)
        # The lifting adds K (g - x) on the columns of the Dirichlet dofs: exactly zero when x
        # carries the Dirichlet values, as every Newton iterate here does (the tangent has
        # identity rows there). Skipping it then saves a tangent kernel per boundary cell.
        if not self._bcs_hold(x):
            dolfinx.fem.petsc.apply_lifting(
                b, [self.fields.jacobian_form], [self.bcs], x0=[x], scale=-1.0
            )
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        dolfinx.fem.petsc.set_bc(b, self.bcs, x, -1.0)

    def assemble_jacobian(self, snes, x: PETSc.Vec, A: PETSc.Mat, P: PETSc.Mat) -> None:
        """The tangent at ``x`` into ``A`` and its factorisation (SNES's Jacobian callback),
        or, within ``lag_rtol`` of the last one in a SNES solve, a chord step that keeps it."""
        if x.handle != self.w.vector.handle:
            x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
            x.copy(self.w.vector)
            self.w.vector.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        lag = self.option("lag_rtol") * self.fields.lag_scale if snes is not None else 0.0
        if lag > 0 and self.tangent_distance() <= lag:
            # chord step: A and its factorisation stay those of the nearby state
            self.lagged_jacobians += 1
            return
        self.jacobian_assemblies += 1
        self.assemble_tangent(self.tangent)  # into ``A``: the SNES passes ``self.A`` back
        if self._setup_options is not None:
            self._factorise()
        x.copy(self._x_jac)
        self._jac_design = self.fields.design_key()
        self._jac_field = float(self.fields.E.value)

    def refresh_tangent(self) -> None:
        """Assemble the tangent at the current ``w`` into ``A``, the matrix the KSP
        factorises (at its next set-up), and record where (``tangent_distance``)."""
        self.assemble_jacobian(None, self.w.vector, self.A, self.A)

    def tangent_matrix(self) -> TangentMatrix:
        """Another ``TangentMatrix`` of ``jacobian_form`` on this state's backend, sharing
        the state's cell assembler (e.g. the tangent at the converged state for GMRES)."""
        return TangentMatrix(
            self.fields.jacobian_form, self.comm, like=self.tangent, fast=self.backend == "fast"
        )

    def assemble_tangent(self, target: TangentMatrix) -> None:
        """Assemble the tangent ``jacobian_form`` at the current ``w`` and design into
        ``target`` (a ``TangentMatrix`` of that form), with the Dirichlet rows."""
        self.fields.sync_indicator()
        target.assemble(self.bcs)

    # -- solver plumbing ---------------------------------------------------------------
    def _create_snes(self) -> PETSc.SNES:
        """SNES from the options database: defaults, then the config's ``solver.petsc``.

        Options given on the command line (``-dea_snes_rtol ...``) win over the defaults; the
        database is restored afterwards, so that another state in the same process (another
        config) does not inherit this config's options.
        """
        prefix = self.cfg.petsc_prefix
        opts = PETSc.Options()
        saved: dict[str, str | None] = {}
        line_search = prefix + "snes_linesearch_type"
        # a line search or atol chosen by the user (config or command line) serves warm
        # solves too
        user_search = opts.hasName(line_search) or any(
            key.startswith("snes_linesearch_") for key in self.cfg.petsc_options
        )
        user_atol = opts.hasName(prefix + "snes_atol") or "snes_atol" in self.cfg.petsc_options
        # a config's file option with no run folder to put it in (``app`` places them)
        petsc_files.unresolved(self.cfg.petsc_options)
        unknowns = self._lambda3_dofs()[1].getSize()  # the condensed system's
        defaults = default_petsc_options(self.comm, self.cfg, self.backend, unknowns)
        self.petsc_defaults = defaults
        # which of the config's options PETSc reads (``snes_solve`` reports the others)
        self._audit = OptionsAudit(prefix, self.cfg.petsc_options, defaults)
        try:
            for key, value in {**defaults, **self.cfg.petsc_options}.items():
                name = prefix + key
                if opts.hasName(name) and key not in self.cfg.petsc_options:
                    continue
                saved[name] = opts.getString(name) if opts.hasName(name) else None
                opts[name] = value
            return self._create_solvers(prefix, user_search, user_atol)
        except PETSc.Error as err:
            refused = self._audit.explain(err, setup=False)  # a value PETSc refuses
            if refused is not None:
                raise refused from None
            raise
        finally:
            self._audit.collect()
            # restored even if PETSc refuses an option, so that no later state inherits it
            for name, old in saved.items():
                if old is None:
                    opts.delValue(name)
                else:
                    opts[name] = old

    def _create_solvers(self, prefix: str, user_search: bool, user_atol: bool) -> PETSc.SNES:
        """The SNES, the warm SNES sharing its KSP, and the condensed PC, from the options
        database as ``_create_snes`` set it."""
        opts = PETSc.Options()
        line_search = prefix + "snes_linesearch_type"
        snes = PETSc.SNES().create(self.comm)
        snes.setOptionsPrefix(prefix)
        snes.setFunction(self.assemble_residual, self.b)
        snes.setJacobian(self.assemble_jacobian, self.A)
        snes.setFromOptions()
        snes.getKSP().setFromOptions()
        # the state's own strategies, the [solver] keys (``config.STRATEGY_KEYS``)
        self._switches = dict(self.cfg.strategies)
        self.condensed = None
        self._setup_options: dict[str, str] | None = None
        if self.cfg.degree == 1 and self.option("condense") and self.backend == "fast":
            self.condensed = self._condense(snes.getKSP())
        elif self.cfg.degree == 1:
            # PCFIELDSPLIT: the petsc backend's default, or a config's choice on either
            self._split_fields(snes.getKSP())
        if self.condensed is None:
            # The linear solver reads some options only when it is set up, at the first
            # factorisation, after ``_create_snes`` restored the options database: the
            # factor's (``mat_mumps_*``), a PCFIELDSPLIT's split solvers' (``fieldsplit_*``).
            # They are kept for then (``_factorise``; ``CondensedPC`` does the same).
            everything = PETSc.Options().getAll()
            self._setup_options = {k: v for k, v in everything.items() if k.startswith(prefix)}
        # warm-started solves: a second SNES on the same KSP (hence the same factorisation)
        self.warm_snes = PETSc.SNES().create(self.comm)
        self.warm_snes.setOptionsPrefix(prefix)
        self.warm_snes.setFunction(self.assemble_residual, self.b)
        self.warm_snes.setJacobian(self.assemble_jacobian, self.A)
        if self.option("warm_full_steps") and not user_search:
            opts[line_search] = "basic"  # the default set above: _create_snes restores it
        self.warm_snes.setFromOptions()
        self.warm_snes.setKSP(snes.getKSP())
        # a nonlinear preconditioner (``npc_snes_type``, e.g. Newton inside ``snes_type
        # anderson``) solves with that KSP too: the state's factorisation and condensation
        for outer in (snes, self.warm_snes):
            if outer.hasNPC():
                outer.getNPC().setKSP(snes.getKSP())
        if not user_atol:
            self.warm_snes.setTolerances(atol=self.option("warm_atol"))
        return snes

    def _lambda3_dofs(self) -> tuple[np.ndarray, PETSc.IS, PETSc.IS]:
        """Which owned (local) dofs are lambda3's, and the global indices of the owned
        displacement and lambda3 dofs."""
        im = self.fields.W.dofmap.index_map
        owned = im.size_local * self.fields.W.dofmap.index_map_bs
        lo = im.local_range[0] * self.fields.W.dofmap.index_map_bs
        is_l_local = np.zeros(owned, dtype=bool)
        lam = self.fields.L_to_W[self.fields.L_to_W < owned]
        is_l_local[lam] = True
        to_is = lambda mask: PETSc.IS().createGeneral(  # noqa: E731
            (np.flatnonzero(mask) + lo).astype(PETSc.IntType), comm=self.comm
        )
        return is_l_local, to_is(~is_l_local), to_is(is_l_local)

    def _split_fields(self, ksp: PETSc.KSP) -> None:
        """Give a ``PCFIELDSPLIT`` (``FIELDSPLIT_SOLVER``: the petsc backend's default; the
        fast backend's with ``condense`` false and those options) its fields ``lambda3``
        and ``u``."""
        pc = ksp.getPC()
        if pc.getType() != PETSc.PC.Type.FIELDSPLIT:
            return  # the config chose another solver of the whole tangent
        _, is_u, is_l = self._lambda3_dofs()
        pc.setFieldSplitIS(("lambda3", is_l), ("u", is_u))

    def _factorise(self) -> None:
        """Set up (factorise) the linear solver (not ``CondensedPC``) for the tangent just
        assembled, with its options put back in the database while it reads them."""
        opts = PETSc.Options()
        added = [key for key in self._setup_options if not opts.hasName(key)]
        for key in added:
            opts[key] = self._setup_options[key]
        try:
            ksp = self.snes.getKSP()
            ksp.setOperators(self.A)
            ksp.setUp()
        finally:
            self._audit.collect()
            for key in added:
                opts.delValue(key)

    def _condense(self, ksp: PETSc.KSP) -> CondensedPC:
        """Make the outer linear solve the exact elimination of lambda3 (``CondensedPC``)."""
        im = self.fields.W.dofmap.index_map
        owned = im.size_local * self.fields.W.dofmap.index_map_bs
        is_l_local, is_u, is_l = self._lambda3_dofs()
        numbering = None
        if self.comm.size > 1:
            # the global indices of the local dofs (ghosts too) among the displacements
            # and among the lambda3, in the numbering of the condensed blocks
            numbering = []
            for mask in (~is_l_local, is_l_local):
                index = fem.Function(self.fields.W)
                index.x.array[:] = -1.0
                start = self.comm.exscan(int(mask.sum())) or 0
                index.x.array[np.flatnonzero(mask)] = start + np.arange(mask.sum())
                index.x.scatter_forward()
                numbering.append(np.rint(index.x.array).astype(np.int64))
            numbering = (*numbering, owned)
        ctx = CondensedPC(
            self.comm,
            is_u,
            is_l,
            self.cfg.petsc_prefix,
            self.tangent,
            numbering=numbering,
        )
        ctx.audit = self._audit  # its inner solver reads the factor's options
        ksp.setType(PETSc.KSP.Type.PREONLY)
        pc = ksp.getPC()
        pc.setType(PETSc.PC.Type.PYTHON)
        pc.setPythonContext(ctx)
        return ctx

    def option(self, key: str):
        """A strategy of the state (a ``[solver]`` key) as it was when the solver was
        created."""
        return self._switches[key]

    def tangent_distance(self) -> float:
        """Relative max-norm distance of the state to where the tangent in ``A`` was assembled.

        ``inf`` if there is none or it was assembled at another design or voltage. After a
        converged Newton solve it is the size of the last Newton step. Collective.
        """
        ok = (
            self._jac_design is not None
            and self._jac_field == float(self.fields.E.value)
            and np.array_equal(self._jac_design, self.fields.design_key())
        )
        if not self.comm.allreduce(ok, op=MPI.LAND):
            return np.inf
        diff = self.dw
        self.w.vector.copy(diff)
        diff.axpy(-1.0, self._x_jac)
        scale = self.w.vector.norm(PETSc.NormType.NORM_INFINITY)
        return diff.norm(PETSc.NormType.NORM_INFINITY) / max(scale, np.finfo(float).tiny)

    def tangent_is_current(self, rtol: float | None = None) -> bool:
        """Whether the factorised tangent may serve at the current state (see
        ``tangent_distance``; ``rtol`` defaults to option ``adjoint_reuse_rtol``)."""
        rtol = self.option("adjoint_reuse_rtol") if rtol is None else rtol
        return rtol > 0 and self.tangent_distance() <= rtol

    def predict(self) -> bool:
        """Chord step ``w <- w - K^-1 R(w)`` with the last factorised tangent, if there is one.

        With the state converged for the previous design, ``R(w)`` at the new design is
        ``dR/dd . delta_d`` to first order: this is the linear (tangent) predictor of the
        design change, computed without assembling ``dR/dd``. Returns whether a step was
        taken (the result is finite).
        """
        self.predicted_norm = np.inf
        if self._jac_design is None:
            return False
        self.w.vector.copy(self.x)
        dolfinx.fem.petsc.set_bc(self.x, self.bcs)
        self.assemble_residual(None, self.x, self.b)
        self.predicted_norm = self.b.norm()
        self.snes.getKSP().solve(self.b, self.dw)
        self.x.axpy(-1.0, self.dw)
        if not np.isfinite(self.x.norm()):
            return False
        self.x.copy(self.w.vector)
        self.w.vector.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        return True

    def snes_solve(
        self, snes: PETSc.SNES | None = None, lag_rtol: float | None = None
    ) -> tuple[bool, int, str]:
        """One SNES solve (default: ``self.snes``) from the current ``w`` (with the BC values
        imposed); ``lag_rtol``: the chord steps' distance for this solve in place of the
        ``lag_rtol`` strategy's (unless that is 0: always Newton steps)."""
        snes = self.snes if snes is None else snes
        self.w.vector.copy(self.x)
        dolfinx.fem.petsc.set_bc(self.x, self.bcs)
        saved = self._switches["lag_rtol"]
        if lag_rtol is not None and saved > 0:
            self._switches["lag_rtol"] = lag_rtol
        try:
            if self._audit.done:
                snes.solve(None, self.x)
            else:
                self._first_solve(snes)
        finally:
            self._switches["lag_rtol"] = saved
        reason = snes.getConvergedReason()
        its = snes.getIterationNumber()
        ok = reason > 0 and bool(np.isfinite(self.x.norm()))
        if ok:
            self.x.copy(self.w.vector)
            self.w.vector.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        self.total_snes_iterations += its
        return ok, its, SNES_REASONS.get(reason, str(reason))

    def _first_solve(self, snes: PETSc.SNES) -> None:
        """The first SNES solve, which factorises the first tangent: then every solver has
        read its options, and those PETSc never read are reported (``ConfigError``, with
        a did-you-mean), as is an option whose value PETSc refuses at the factorisation."""
        try:
            snes.solve(None, self.x)
        except PETSc.Error as err:
            refused = self._audit.explain(err)
            if refused is not None:
                raise refused from None
            raise
        self._audit.finish(self.comm)

    def anderson_solve(
        self, memory: int, atol: float | None = None, rtol: float = 0.0
    ) -> tuple[bool, int, str]:
        """Warm solve from the current ``w``: a Newton step, then accelerated chord steps.

        The Newton step factorises the tangent at ``w``; the chord steps
        ``f_k = -K^-1 R(x_k)`` reuse that factorisation, and Anderson mixing (Walker & Ni,
        type II, the last ``memory`` differences) takes
        ``x_{k+1} = x_k + f_k - (dX + dF) g`` with ``g`` minimising ``|f_k - dF g|``
        (the small least-squares problem from reduced dot products, so every rank takes the
        same step; the Gram matrix is kept, each step adds its new row in one reduction). A
        step that finds the residual less than 10 x below that of 5 steps before (the
        factorisation too far from the tangent, as after a large design change) is a Newton
        step again, with the history cleared. After a predictor (``predict``) that took the
        residual down fast enough (``anderson.chord_first``: a small design change) the
        steps begin as chord steps on the predictor's factorisation, until one reduces the
        residual less than 10 x (then a Newton step). Stops at ``atol`` on ``|R|`` (default:
        the warm SNES's) or ``rtol`` times the first ``|R|``, fails after its ``max_it``
        steps or on a non-finite residual (the caller then runs Newton).

        Returns:
            ``(converged, steps, reason)`` like ``snes_solve``.
        """
        ok, its, reason = anderson_steps(self, memory, self.predicted_norm, atol, rtol)
        self.predicted_norm = np.inf  # one solve per prediction
        self.total_snes_iterations += its
        if ok:
            self.x.copy(self.w.vector)
            self.w.vector.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        return ok, its, reason
