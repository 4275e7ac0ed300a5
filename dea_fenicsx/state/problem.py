"""Nonlinear electromechanical state of the framed membrane, solved by PETSc SNES.

``MembraneState`` composes its parts, one concern each: ``StateFields`` (spaces, design
fields and their indicator, the forms compiled once: ``state.fields``, with the indicator's
cell means in ``state.indicator``), ``StateSolver`` (tangent, SNES and KSP, the warm-solve
strategies: ``state.solvers``, ``state.anderson``), ``LoadPath`` (the prestretch, then the
voltage by continuation with step halving: ``state.continuation``) and
``StateFunctionals`` (the targets' displacements, energy and areas:
``state.functionals``). The state's attributes and methods that the optimiser and the
application use are those of its parts, named on the state (``_Part``).
"""

from __future__ import annotations

import dolfinx
import numpy as np
from dolfinx import fem

from dea_fenicsx.config import Config
from dea_fenicsx.linalg.backend import resolve as resolve_backend
from dea_fenicsx.meshes import body_group
from dea_fenicsx.state.continuation import LoadPath
from dea_fenicsx.state.errors import SolveInfo
from dea_fenicsx.state.fields import StateFields
from dea_fenicsx.state.functionals import StateFunctionals
from dea_fenicsx.state.meshing import frame_facets
from dea_fenicsx.state.solvers import StateSolver


class _Part:
    """An attribute of the state that is one of its part's (read and written there)."""

    def __init__(self, part: str) -> None:
        self.part = part

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, state, owner=None):
        if state is None:
            return self
        return getattr(getattr(state, self.part), self.name)

    def __set__(self, state, value) -> None:
        setattr(getattr(state, self.part), self.name, value)


class MembraneState:
    """The framed, prestretched membrane with an electrode indicator, and its SNES solver.

    Its parts: ``fields`` (``StateFields``), ``solver`` (``StateSolver``), ``path``
    (``LoadPath``) and ``functionals`` (``StateFunctionals``); the names in ``PARTS`` are
    theirs, read and written on the state.
    """

    def __init__(
        self, cfg: Config, mesh_data, electrode: str = "levelset", support: str = "frame"
    ) -> None:
        """Set up spaces, forms (compiled once) and the solver.

        Args:
            cfg: Validated configuration.
            mesh_data: ``dea_fenicsx.meshes.MeshData`` with a facet group named ``frame``
                (the square builders) or one per boundary part of ``cfg.membrane``
                (``meshes.outline_membrane``).
            electrode: ``"levelset"``: the indicator is the smoothed Heaviside of a scalar
                Lagrange field ``design`` (interpolated from the grid); ``"cells"``: a sharp
                cell-wise indicator ``design`` in DG0 (for conforming meshes).
            support: ``"frame"``: the rigid frame holds ``u = (diag(lambda_x, lambda_y) - I)
                X`` on the facet group ``frame`` or the clamped parts; ``"free"``: an
                unframed membrane held only on its symmetry lines (``u_x = 0`` on ``X = 0``,
                ``u_y = 0`` on ``Y = 0``), for verification.
        """
        self.cfg = cfg
        self.mesh_data = mesh_data
        self.mesh = mesh_data.mesh
        self.comm = self.mesh.comm
        # "fast" (the C helpers) or "petsc" (DOLFINx and PETSc only): ``dea_fenicsx.linalg.backend``
        self.backend = resolve_backend(cfg.backend, self.comm)
        body_cells = [mesh_data.cells(body_group(k)) for k in range(len(cfg.bodies))]
        self.fields = StateFields(cfg, self.mesh, electrode, self.backend == "fast", body_cells)
        self.u_frame = fem.Function(self.fields.V)
        self.bcs = self._supports(support, mesh_data)
        self.solver = StateSolver(cfg, self.fields, self.bcs, self.backend)
        self.functionals = StateFunctionals(cfg, self.fields)
        self.path = LoadPath(
            cfg, self.fields, self.solver, self.u_frame, self.functionals.set_reference
        )

    def _supports(self, support: str, mesh_data) -> list:
        fdim = self.mesh.topology.dim - 1
        if support == "frame":
            # u = (diag(lambda_x, lambda_y) - I) X on the clamped parts, scaled by the
            # prestretch load factor; the free parts are traction free (natural)
            frame = frame_facets(self.cfg, mesh_data)
            dofs = fem.locate_dofs_topological((self.W.sub(0), self.V), fdim, frame)
            return [fem.dirichletbc(self.u_frame, dofs, self.W.sub(0))]
        if support == "free":
            bcs = []
            for i in range(2):
                # mesh edges on the symmetry line X_i = 0 (topological: robust in parallel)
                edges = dolfinx.mesh.locate_entities(
                    self.mesh, fdim, lambda X, i=i: np.isclose(X[i], 0.0, atol=1e-12)
                )
                Wi = self.W.sub(0).sub(i)
                Vi, _ = Wi.collapse()
                dofs = fem.locate_dofs_topological((Wi, Vi), fdim, edges)
                bcs.append(fem.dirichletbc(fem.Function(Vi), dofs, Wi))
            return bcs
        raise ValueError(f"support must be 'frame' or 'free', not {support!r}")

    def solve(
        self, voltage: float | None = None, warm: bool = True, ramp: bool = True
    ) -> SolveInfo:
        """Solve at ``voltage`` (V; default: the configured one).

        With ``warm`` the current state (e.g. the previous design's solution) is the initial
        guess of a direct solve at the target voltage; if that fails (unless ``ramp`` is
        false: a continuation step, ``state.stability``), or without ``warm``, the voltage is
        ramped from the prestretched state in ``voltage_steps`` steps, each halved on
        failure up to ``max_halvings`` times.

        Raises:
            SolverDivergedError: naming the voltage reached; the state is the last converged.
        """
        return self.path.solve(voltage, warm, ramp)

    def reference_prestretch(self) -> None:
        """The prestretched reference (``w_pre``), solved where there is none yet: a
        viscoelastic membrane's as a march starts it (``timestep.prestretch``: relaxed, or
        held for ``[time]``'s hold), not the virgin membrane's instantaneous stretch, which
        the maps of its masks and its smallest stretch read before (a VHB strip's mask 0.11
        mm off, its gap 29.11 against 29.21 mm). Collective."""
        if self.w_pre is not None:
            return
        if self.fields.viscous is None:
            self.solve_prestretch()
            return
        from dea_fenicsx.state.timestep import prestretch

        prestretch(self, self.cfg.time.hold if self.cfg.time is not None else None)

    def set_design_values(self, values: np.ndarray) -> None:
        """Set the local (owned + ghost) values of the design field."""
        self.fields.design.x.array[:] = values

    @property
    def chi_cells(self) -> fem.Function | None:
        """The cell means of chi that the one-point state forms read (None: they read chi)."""
        indicator = self.fields.indicator
        return None if indicator is None else indicator.chi_cells

    def ndofs(self) -> int:
        """Global number of state unknowns."""
        im = self.W.dofmap.index_map
        return im.size_global * self.W.dofmap.index_map_bs

    def ncells(self) -> int:
        """Global number of cells."""
        return self.mesh.topology.index_map(self.mesh.topology.dim).size_global

    def split(self) -> tuple[fem.Function, fem.Function]:
        """Collapsed copies of ``u`` (m) and ``lambda3``."""
        u = fem.Function(self.V, name="u")
        u.x.array[:] = self.w.x.array[self.V_to_W]
        lam3 = fem.Function(self.L, name="lambda3")
        lam3.x.array[:] = self.w.x.array[self.L_to_W]
        return u, lam3


#: The state's attributes that are its parts', by part.
PARTS = {
    "fields": (
        "W V L V_to_W L_to_W w Q designs design eps indicators electrode_scales chi "
        "field_chi electrode E F dx energy_form residual_form jacobian_form adjoint "
        "sensitivity_forms sensitivity_form sensitivity_assemblers sensitivity_assembler "
        "area_forms area_form design_key set_electrode_voltages"
    ),
    "solver": (
        "tangent A b snes warm_snes condensed residual_assembler residual_assemblies "
        "jacobian_assemblies lagged_jacobians total_snes_iterations refresh_tangent "
        "tangent_matrix assemble_tangent tangent_distance tangent_is_current"
    ),
    "path": "voltage w_pre set_state solve_prestretch",
    "functionals": (
        "targets directions u_pre_targets target_displacements directional_displacements "
        "objective energy area springs"
    ),
}


def _name_parts(cls: type) -> None:
    """Give ``cls`` the attributes of ``PARTS`` as ``_Part`` descriptors."""
    for part, names in PARTS.items():
        for name in names.split():
            attr = _Part(part)
            attr.__set_name__(cls, name)
            setattr(cls, name, attr)


_name_parts(MembraneState)
