"""Glued bodies in the membrane state: their stiffer material (a cellwise factor of the
membrane's constants), the springs and dead forces on them (``forms.body_load_energy``,
in the Gibbs energy: tangent and adjoint stay ``ufl.derivative``'s) and their mean
displacements and rotations, linear functionals of the state vector.

Load path: the dead forces grow with the prestretch (``load_factor``) and stay; the
springs are attached to the prestretched membrane (``attach_springs``): at rest there, so
they resist the voltage-induced motion only, the stroke a target measures.
"""

from __future__ import annotations

import math

import dolfinx
import dolfinx.fem.petsc
import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from dea_fenicsx import forms
from dea_fenicsx.config import Config

#: A rotation target's row in the targets' displacements: its rotation (rad) times this,
#: so that one degree of rotation counts as one millimetre in the objective.
ROTATION_SCALE = 1e-3 * 180.0 / math.pi


class StateBodies:
    """The cellwise material factor, load densities and mean functionals of the bodies."""

    def __init__(
        self, cfg: Config, V: fem.FunctionSpace, V_to_W: np.ndarray, body_cells: list
    ) -> None:
        """Set the cellwise fields of the bodies.

        Args:
            cfg: Validated configuration (``cfg.bodies``).
            V: The (collapsed) displacement space.
            V_to_W: Its local dofs' indices in the mixed space.
            body_cells: Local cell indices of each body (``meshes.body_group``).
        """
        mesh = V.mesh
        self.cfg = cfg
        self.comm = mesh.comm
        owned = mesh.topology.index_map(mesh.topology.dim).size_local
        D0 = fem.FunctionSpace(mesh, ("DG", 0))
        # each body's owned cells as their DG0 dofs (the dofmap renumbers the cells)
        cell_dof = D0.dofmap.list.array
        self._cells = [cell_dof[np.asarray(c)[np.asarray(c) < owned]] for c in body_cells]
        self._indicator = fem.Function(D0)
        area_form = fem.form(self._indicator * ufl.dx)
        self.areas = [self._assemble_area(area_form, c) for c in self._cells]
        self.stiffness = fem.Function(D0, name="stiffness")
        self.stiffness.x.array[:] = 1.0
        # 0 on the bodies' cells: the electrode indicator's factor (never electroded)
        self.paintable = fem.Function(D0, name="paintable")
        self.paintable.x.array[:] = 1.0
        self.spring = fem.Function(fem.TensorFunctionSpace(mesh, ("DG", 0), shape=(2, 2)))
        self.force = fem.Function(fem.VectorFunctionSpace(mesh, ("DG", 0)))
        mu = cfg.constants["mu"]
        for b, cells, area in zip(cfg.bodies, self._cells, self.areas, strict=True):
            self.stiffness.x.array[cells] = b.shear_modulus / mu
            self.paintable.x.array[cells] = 0.0
            P = np.eye(2) if b.direction is None else np.outer(b.direction, b.direction)
            self.spring.x.array.reshape(-1, 4)[cells] = (b.spring / area * P).ravel()
            self.force.x.array.reshape(-1, 2)[cells] = np.asarray(b.force) / area
        for f in (self.stiffness, self.paintable, self.spring, self.force):
            f.x.scatter_forward()
        self.u_rest = fem.Function(V, name="u_rest")
        self.spring_on = fem.Constant(mesh, PETSc.ScalarType(0.0))
        self.load_factor = fem.Constant(mesh, PETSc.ScalarType(0.0))
        self._V_to_W = V_to_W
        self._rows = self._mean_rows(V, V_to_W)

    def _assemble_area(self, form: fem.FormMetaClass, cells: np.ndarray) -> float:
        self._indicator.x.array[:] = 0.0
        self._indicator.x.array[cells] = 1.0
        self._indicator.x.scatter_forward()
        return self.comm.allreduce(fem.assemble_scalar(form), op=MPI.SUM)

    def _mean_rows(self, V: fem.FunctionSpace, V_to_W: np.ndarray) -> list:
        """Per body the coefficients (owned dofs of the mixed space) of its mean ``u_x``,
        mean ``u_y`` and mean rotation ``1/2 (du_y/dX - du_x/dY)``."""
        v = ufl.TestFunction(V)
        weight = self._indicator
        forms_ = [
            fem.form(weight * v[0] * ufl.dx),
            fem.form(weight * v[1] * ufl.dx),
            fem.form(weight * 0.5 * (v[1].dx(0) - v[0].dx(1)) * ufl.dx),
        ]
        n_owned = V.dofmap.index_map.size_local * V.dofmap.index_map_bs
        idx = V_to_W[:n_owned]
        rows = []
        for cells, area in zip(self._cells, self.areas, strict=True):
            self._indicator.x.array[:] = 0.0
            self._indicator.x.array[cells] = 1.0 / area
            self._indicator.x.scatter_forward()
            coeffs = []
            for form in forms_:
                vec = dolfinx.fem.petsc.assemble_vector(form)
                vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
                c = vec.array.copy()
                vec.destroy()
                keep = np.flatnonzero(c)
                coeffs.append((idx[keep], c[keep]))
            rows.append(coeffs)
        return rows

    def constants(self, constants: dict) -> dict:
        """The material constants with the moduli scaled cellwise (UFL expressions)."""
        scaled = dict(constants)
        for key in ("mu", "kappa"):
            scaled[key] = constants[key] * self.stiffness
        return scaled

    def energy(self, u, dx) -> ufl.Form:
        """The loads' potential (J): springs once attached, forces by the load factor."""
        return (
            forms.body_load_energy(
                u, self.u_rest, self.spring_on * self.spring, self.load_factor * self.force
            )
            * dx
        )

    def attach_springs(self, w: np.ndarray) -> None:
        """The springs at rest at the state ``w`` (local values): the prestretched one."""
        self.u_rest.x.array[:] = w[self._V_to_W]
        self.spring_on.value = 1.0

    def means(self, x: np.ndarray) -> np.ndarray:
        """Per body its mean ``u_x``, ``u_y`` (m) and mean rotation (rad) in the state
        ``x`` (local values), shape (bodies, 3), identical on every rank."""
        out = np.array([[c @ x[i] for i, c in body] for body in self._rows]).reshape(-1, 3)
        return self.comm.allreduce(out, op=MPI.SUM)

    def add_mean_gradient(self, g: np.ndarray, body: int, weights: np.ndarray) -> None:
        """Add ``d/dx (weights . (mean u_x, mean u_y, mean rotation))`` of ``body`` into a
        local dof array (owned entries only: a reverse scatter leaves them as they are)."""
        for (i, c), w in zip(self._rows[body], weights, strict=True):
            if w:
                g[i] += w * c

    def spring_report(self, x: np.ndarray, x_rest: np.ndarray) -> list[dict]:
        """Per body with a spring: its force on the body (N) and the work done against it
        (J) from the prestretched state ``x_rest`` to ``x`` (both local values)."""
        delta = self.means(x)[:, :2] - self.means(x_rest)[:, :2]
        out = []
        for b, d in zip(self.cfg.bodies, delta, strict=True):
            if b.spring <= 0.0:
                continue
            P = np.eye(2) if b.direction is None else np.outer(b.direction, b.direction)
            stretch = P @ d
            force = -b.spring * stretch
            out.append(
                {
                    "body": b.name,
                    "displacement_mm": [round(float(v) * 1e3, 9) for v in d],
                    "spring_force_N": [round(float(v), 12) for v in force],
                    "spring_force_magnitude_N": round(float(np.hypot(*force)), 12),
                    "spring_work_J": round(0.5 * b.spring * float(stretch @ stretch), 15),
                }
            )
        return out


class TargetFunctional:
    """The targets' displacements as linear functionals of the state vector: point values
    (``PointFunctional``) and, for body targets, the body's mean displacement or its
    mean rotation (``(ROTATION_SCALE * rotation, 0)``). The interface of
    ``PointFunctional``: ``values``, ``add_gradient``."""

    def __init__(self, cfg: Config, points, bodies: StateBodies) -> None:
        """Sort the targets into points and bodies' rows.

        Args:
            cfg: Validated configuration (``cfg.targets``, ``cfg.bodies``).
            points: ``PointFunctional`` of the point targets, in their order (None: none).
            bodies: The state's bodies.
        """
        names = [b.name for b in cfg.bodies]
        self.points = points
        self.npoints = len(cfg.targets)
        self._point_rows = [i for i, t in enumerate(cfg.targets) if not t.body]
        self._body_rows = [
            (i, names.index(t.body), t.rotation) for i, t in enumerate(cfg.targets) if t.body
        ]
        self.bodies = bodies

    def values(self, x: np.ndarray, components: int = 2) -> np.ndarray:
        """The targets' displacements, shape (targets, components)."""
        out = np.zeros((self.npoints, components))
        if self.points is not None:
            out[self._point_rows] = self.points.values(x, components)
        means = self.bodies.means(x)
        for i, b, rotation in self._body_rows:
            if rotation:
                out[i, 0] = ROTATION_SCALE * means[b, 2]
            else:
                out[i, :2] = means[b, :2]
        return out

    def add_gradient(self, g: np.ndarray, weights: np.ndarray) -> None:
        """Add ``d/dx sum_i weights_i . value_i`` into a local dof array (owned + ghosts)."""
        if self.points is not None:
            self.points.add_gradient(g, weights[self._point_rows])
        for i, b, rotation in self._body_rows:
            w = weights[i]
            row = [0.0, 0.0, ROTATION_SCALE * w[0]] if rotation else [w[0], w[1], 0.0]
            self.bodies.add_mean_gradient(g, b, np.array(row))
