"""Nonlinear electromechanical state of the framed membrane, solved by PETSc SNES.

Modules: ``problem`` (``MembraneState``, composed of one part per concern, and its
boundary conditions), ``fields`` (spaces, design fields, indicator and compiled forms),
``indicator`` (the cell means of a level set's indicator for the one-point forms),
``solvers`` (tangent, SNES and linear-solver set-up, predictor and warm solves),
``anderson`` (the accelerated chord steps of warm solves), ``continuation`` (the load path:
prestretch, then voltage), ``functionals`` (target displacements, energy, areas),
``options`` (the solver defaults per backend), ``points`` (point values as linear
functionals), ``errors`` (``SolverDivergedError``, ``SolveInfo``), ``stability`` (the
smallest tangent eigenvalue, the critical voltage of a design), ``margins`` (electric
breakdown and tension margins of a state), ``viscous`` (the internal variables of a
viscoelastic material at the quadrature points and their backward-Euler update),
``timestep`` (``march``: the state stepped through a voltage history) and ``timeadjoint``
(its discrete adjoint backward in time); the last five are imported on their own.

Imports: DOLFINx/PETSc, ``dea_fenicsx.forms``, ``dea_fenicsx.linalg`` and
``dea_fenicsx.config``; not the level set, the optimiser or the application.
"""

from dea_fenicsx.state.errors import SNES_REASONS, SolveInfo, SolverDivergedError
from dea_fenicsx.state.options import (
    DEFAULT_PETSC_OPTIONS,
    FIELDSPLIT_SOLVER,
    JIT_OPTIONS,
    PARALLEL_SOLVER,
    SERIAL_SOLVER,
    SIMPLICIAL_BELOW,
    default_petsc_options,
)
from dea_fenicsx.state.points import PointFunctional
from dea_fenicsx.state.problem import MembraneState

__all__ = [
    "DEFAULT_PETSC_OPTIONS",
    "FIELDSPLIT_SOLVER",
    "JIT_OPTIONS",
    "PARALLEL_SOLVER",
    "SERIAL_SOLVER",
    "SIMPLICIAL_BELOW",
    "SNES_REASONS",
    "MembraneState",
    "PointFunctional",
    "SolveInfo",
    "SolverDivergedError",
    "default_petsc_options",
]
