"""The functionals of a membrane state: the targets' displacements (the objective: points,
bodies' mean displacements and rotations), the Gibbs free energy and the electrode areas."""

from __future__ import annotations

import numpy as np
from dolfinx import fem
from mpi4py import MPI

from dea_fenicsx.config import Config
from dea_fenicsx.state.bodies import TargetFunctional
from dea_fenicsx.state.fields import StateFields
from dea_fenicsx.state.points import PointFunctional


class StateFunctionals:
    """Point functionals (the targets' voltage-induced displacements) and body functionals
    (energy, areas) of the state in ``fields``."""

    def __init__(self, cfg: Config, fields: StateFields) -> None:
        """Locate the target points (``cfg.targets``) in the mesh."""
        self.fields = fields
        self.comm = fields.W.mesh.comm
        if fields.bodies is None:
            self.targets = PointFunctional(
                fields.V, np.array([t.point for t in cfg.targets]), fields.V_to_W
            )
        else:
            points = [t.point for t in cfg.targets if not t.body]
            located = PointFunctional(fields.V, np.array(points), fields.V_to_W) if points else None
            self.targets = TargetFunctional(cfg, located, fields.bodies)
        self.directions = np.array([t.direction for t in cfg.targets])
        self.u_pre_targets: np.ndarray | None = None
        self.w_pre: np.ndarray | None = None

    def set_reference(self, values: np.ndarray) -> None:
        """The prestretched state's local values: the reference of the displacements (and
        where the bodies' springs are at rest)."""
        self.u_pre_targets = self.targets.values(values)
        self.w_pre = values.copy()
        if self.fields.bodies is not None:
            self.fields.bodies.attach_springs(values)

    def springs(self) -> list[dict]:
        """Each spring's force (N) and the work done against it (J) since the prestretched
        state (``StateBodies.spring_report``; empty without springs)."""
        if self.fields.bodies is None or self.w_pre is None:
            return []
        return self.fields.bodies.spring_report(self.fields.w.x.array, self.w_pre)

    def target_displacements(self) -> np.ndarray:
        """Voltage-induced displacements ``u(p_i) - u_pre(p_i)`` (m), shape (M, 2)."""
        return self.targets.values(self.fields.w.x.array) - self.u_pre_targets

    def directional_displacements(self) -> np.ndarray:
        """``T_i . (u(p_i) - u_pre(p_i))`` (m), shape (M,)."""
        return np.sum(self.target_displacements() * self.directions, axis=1)

    def objective(self) -> float:
        """``J = -sum_i T_i . (u(p_i) - u_pre(p_i))`` (m)."""
        return -float(np.sum(self.directional_displacements()))

    def energy(self) -> float:
        """Total Gibbs free energy (J)."""
        self.fields.sync_indicator()
        return self.comm.allreduce(fem.assemble_scalar(self.fields.energy_form), op=MPI.SUM)

    def area(self, electrode: int = 0) -> float:
        """Area ``int chi_i dA`` of an electrode on the mesh (m^2, reference configuration)."""
        form = self.fields.area_forms[electrode]
        return self.comm.allreduce(fem.assemble_scalar(form), op=MPI.SUM)
