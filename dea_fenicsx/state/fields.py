"""Spaces, functions and compiled forms of the membrane state: its discretisation.

Unknowns: in-plane displacement ``u`` (vector Lagrange, degree k) and thickness stretch
``lambda3`` (discontinuous, degree k-1, so that the plane-stress condition holds cell by
cell). Residual and tangent are ``ufl.derivative`` of one Gibbs free energy
(``dea_fenicsx.forms``).
"""

from __future__ import annotations

import dolfinx
import numpy as np
import ufl
from dolfinx import fem
from petsc4py import PETSc

from dea_fenicsx import forms
from dea_fenicsx.config import Config
from dea_fenicsx.linalg.tangent import vector_assembler
from dea_fenicsx.state.bodies import StateBodies
from dea_fenicsx.state.indicator import CellIndicator
from dea_fenicsx.state.options import JIT_OPTIONS
from dea_fenicsx.state.viscous import InternalVariables


class StateFields:
    """The mixed space of ``(u, lambda3)``, the design fields and their indicator, the field
    ``E = V / H`` and the forms of the state (energy, residual, tangent, the design
    sensitivities, the electrode areas), compiled once.
    """

    def __init__(
        self,
        cfg: Config,
        mesh: dolfinx.mesh.Mesh,
        electrode: str,
        fast: bool,
        body_cells: list | None = None,
    ) -> None:
        """Build the spaces, the design indicator and the forms.

        Args:
            cfg: Validated configuration.
            mesh: The membrane's mesh.
            electrode: ``"levelset"``: the indicator is the smoothed Heaviside of a scalar
                Lagrange field ``design``; ``"cells"``: a sharp cell-wise indicator in DG0.
            fast: Whether the C cell loops assemble (the fast backend).
            body_cells: With ``cfg.bodies``, the local cells of each body.
        """
        self.cfg = cfg
        self.electrode = electrode
        k = cfg.degree
        cell = mesh.ufl_cell()
        Ue = ufl.VectorElement("Lagrange", cell, k)
        Le = ufl.FiniteElement("DG", cell, k - 1)
        self.W = fem.FunctionSpace(mesh, ufl.MixedElement([Ue, Le]))
        self.V, V_to_W = self.W.sub(0).collapse()
        self.V_to_W = np.asarray(V_to_W, dtype=np.int32)
        self.L, L_to_W = self.W.sub(1).collapse()
        self.L_to_W = np.asarray(L_to_W, dtype=np.int32)
        self.w = fem.Function(self.W, name="state")
        # glued bodies: their material factor and loads (None without bodies: the forms
        # of before them, bit for bit)
        self.bodies: StateBodies | None = None
        self.constants = cfg.constants
        # the factor of ``solver.lag_rtol``: a relative change of the state moves the
        # residual of a body k times stiffer k times more (with bodies 1000 x stiffer, chord
        # steps at lag_rtol = 1e-2 diverged at a prestretch of 1.01; Newton took 4 steps)
        self.lag_scale = 1.0
        if cfg.bodies:
            self.bodies = StateBodies(cfg, self.V, self.V_to_W, body_cells)
            self.constants = self.bodies.constants(cfg.constants)
            ratio = max(b.shear_modulus for b in cfg.bodies) / cfg.constants["mu"]
            self.lag_scale = 1.0 / max(1.0, ratio)
        self._designs(cfg, mesh, electrode)
        self.E = fem.Constant(mesh, PETSc.ScalarType(0.0))
        u, lam3 = ufl.split(self.w)
        self.F = forms.deformation_gradient(u, lam3)
        self.dx = ufl.dx(metadata={"quadrature_degree": max(2 * k, 2) + 2})
        # With P1 displacements and lambda3 in DG0 on triangles F is constant in a cell, and
        # the energy density is affine in chi: the cell's energy is exactly its area times
        # the density at the cell mean of chi. The state's forms then integrate with one
        # point (faster assembly: docs/decisions.md), a level set's chi through its cell
        # means (``CellIndicator``).
        one_point = k == 1 and mesh.topology.cell_type == dolfinx.mesh.CellType.triangle
        self.indicator: CellIndicator | None = None
        if one_point and electrode == "levelset":
            self.indicator = CellIndicator(mesh, self.chi, self.dx, fast, self.design_key)
        # a viscoelastic material: the branches' C_v at the points of the state's forms
        self.viscous: InternalVariables | None = None
        if cfg.branches:
            degree = max(2 * k, 2) + 2
            self.viscous = InternalVariables(mesh, cfg.branches, self.F, one_point, degree)
        self._forms(one_point, fast)

    def _designs(self, cfg: Config, mesh: dolfinx.mesh.Mesh, electrode: str) -> None:
        """The design field of each electrode, their indicators and the indicator ``chi`` of
        the electrical energy."""
        # one design field per electrode (``cfg.electrodes``; one without them), and with
        # several electrodes each one's field scale V_i / V (``set_electrode_voltages``):
        # the electrical energy is quadratic in the field and linear in the indicator, so
        # sum_i chi_i W_e(V_i / H) = (sum_i s_i^2 chi_i) W_e(V / H), one field E = V / H
        count = max(1, len(cfg.electrodes))
        self.eps: fem.Constant | None = None
        if electrode == "levelset":
            self.Q = fem.FunctionSpace(mesh, ("Lagrange", cfg.degree))
            names = ["phi"] if count == 1 else [f"phi_{e.name}" for e in cfg.electrodes]
            self.designs = [fem.Function(self.Q, name=n) for n in names]
            self.eps = fem.Constant(mesh, PETSc.ScalarType(cfg.smoothing))
            indicators = [forms.heaviside(d, self.eps) for d in self.designs]
        elif electrode == "cells":
            self.Q = fem.FunctionSpace(mesh, ("DG", 0))
            names = ["chi"] if count == 1 else [f"chi_{e.name}" for e in cfg.electrodes]
            self.designs = [fem.Function(self.Q, name=n) for n in names]
            indicators = list(self.designs)
        else:
            raise ValueError(f"electrode must be 'levelset' or 'cells', not {electrode!r}")
        self.design = self.designs[0]
        if self.bodies is not None:
            # the bodies are never electroded, whatever the design field there
            indicators = [self.bodies.paintable * c for c in indicators]
        self.indicators = indicators
        self.electrode_scales: list[fem.Constant] = []
        if count == 1:
            self.chi = indicators[0]
            # the indicator of the true field chi E (the electrode's field where chi = 1)
            self.field_chi = self.chi
        else:
            self.electrode_scales = [fem.Constant(mesh, PETSc.ScalarType(1.0)) for _ in names]
            pairs = list(zip(self.electrode_scales, indicators, strict=True))
            self.chi = sum(s**2 * c for s, c in pairs)
            self.field_chi = sum(s * c for s, c in pairs)

    def _energy(self, chi, dx) -> ufl.Form:
        cfg = self.cfg
        if self.viscous is None:
            energy = forms.gibbs_energy(
                self.F,
                cfg.material,
                self.constants,
                cfg.permittivity,
                self.E,
                chi,
                cfg.thickness,
                dx,
            )
            if self.bodies is not None:
                energy += self.bodies.energy(ufl.split(self.w)[0], dx)
            return energy
        # at fixed internal variables: the state of one time step given its C_v
        W = forms.viscoelastic_energy_density(
            self.F, cfg.material, cfg.constants, cfg.permittivity, self.E, chi,
            self.viscous.energy_branches, self.viscous.q,
        )  # fmt: skip
        return cfg.thickness * W * dx

    def _forms(self, one_point: bool, fast: bool) -> None:
        """The state's forms (one-point where exact) and the sensitivity and area forms."""
        energy = self._energy(self.chi, self.dx)
        state_energy = energy
        if one_point:
            chi_mean = self.chi if self.indicator is None else self.indicator.chi_cells
            state_energy = self._energy(chi_mean, ufl.dx(metadata={"quadrature_degree": 0}))
        self.energy_form = fem.form(state_energy, jit_params=JIT_OPTIONS)
        self.state_energy = state_energy  # the UFL energy of the residual (the time adjoint's)
        R = ufl.derivative(state_energy, self.w, ufl.TestFunction(self.W))
        self.residual_form = fem.form(R, jit_params=JIT_OPTIONS)
        self.jacobian_form = fem.form(
            ufl.derivative(R, self.w, ufl.TrialFunction(self.W)), jit_params=JIT_OPTIONS
        )
        # Sensitivity of the residual to each design field, contracted with an adjoint state
        # (from chi at the quadrature points: the same as through its cell mean).
        self.adjoint = fem.Function(self.W, name="adjoint")
        R_adj = ufl.derivative(energy, self.w, self.adjoint)
        self.sensitivity_forms = [
            fem.form(ufl.derivative(R_adj, d, ufl.TestFunction(self.Q)), jit_params=JIT_OPTIONS)
            for d in self.designs
        ]
        self.sensitivity_form = self.sensitivity_forms[0]
        self.area_forms = [fem.form(c * self.dx, jit_params=JIT_OPTIONS) for c in self.indicators]
        self.area_form = self.area_forms[0]
        # the design sensitivity by the C cell loop where it applies (into the local array
        # with its ghosts, summed into the owners after): DOLFINx's vectors bit for bit
        self.sensitivity_assemblers = [vector_assembler(f, fast) for f in self.sensitivity_forms]
        self.sensitivity_assembler = self.sensitivity_assemblers[0]

    def sync_indicator(self) -> None:
        """Bring the cell means of chi in step with the design (where the forms use them)."""
        if self.indicator is not None:
            self.indicator.sync()

    def design_key(self) -> np.ndarray:
        """A copy of what the indicator depends on: the design fields' local values, the
        smoothing of a level-set electrode and, with several electrodes, their field scales
        (caches compare it)."""
        scales = [float(s.value) for s in self.electrode_scales]
        if self.electrode == "levelset":
            scales.append(float(self.eps.value))
        return np.concatenate([d.x.array for d in self.designs] + [np.array(scales)])

    def set_electrode_voltages(self, voltages) -> float:
        """Drive each electrode at its voltage (V, in the order of ``cfg.electrodes``).

        Returns:
            The voltage ``V = max |V_i|`` to solve at; each electrode's field scale is
            ``V_i / V`` (all 0 when every voltage is 0; the energy sees its square).
        """
        if len(voltages) != len(self.designs):
            raise ValueError(f"{len(voltages)} voltages for {len(self.designs)} electrodes")
        top = max(abs(float(v)) for v in voltages)
        if not self.electrode_scales:
            return top
        for scale, v in zip(self.electrode_scales, voltages, strict=True):
            scale.value = float(v) / top if top > 0 else 0.0
        return top

    def set_load_factor(self, factor: float) -> None:
        """The fraction of the bodies' dead forces applied (they grow with the prestretch)."""
        if self.bodies is not None:
            self.bodies.load_factor.value = factor

    def set_field(self, voltage: float) -> None:
        """The field ``E = V / H`` of the forms at ``voltage`` (V)."""
        self.E.value = voltage / self.cfg.thickness
