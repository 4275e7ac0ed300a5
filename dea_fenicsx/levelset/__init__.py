"""Level-set machinery on a Cartesian grid over the membrane (paper Section II, Appendix C).

The design variable of dea-fenicsx is a level-set function ``phi`` sampled at the nodes of a
uniform Cartesian grid over the reference membrane D, independent of the finite element mesh.

Conventions (relied upon by the rest of the package):

* SI units (metres). The default grid is 81 x 81 nodes over D = [-0.02, 0.02]^2 (0.5 mm).
* ``phi`` has shape ``(ny, nx)``: the row index is y. ``phi > 0`` inside the electrode.
* Hamilton-Jacobi update ``d(phi)/dt = |grad phi| V_n``: a positive normal speed ``V_n``
  moves the boundary outward, i.e. it grows the electrode (with the outward normal
  ``n = -grad(phi)/|grad(phi)|``; the paper's eq. (3) prints the opposite sign).

Modules:

* ``grid``: :class:`Grid`, :class:`LevelSetFileError`.
* ``hj``: :func:`hj_step`, :func:`evolve`, :func:`cfl_time_step` (second-order ENO upwind
  differences with a Godunov Hamiltonian, Osher-Sethian; TVD Runge-Kutta in time).
* ``reinit``: :func:`reinitialize` (fast marching, scikit-fmm), :func:`extend_velocity`, the
  H1 regularisation :func:`regularize` of a velocity.
* ``area``: :func:`heaviside` (the numpy twin of the UFL one of the state),
  :func:`smoothed_area` and its exact nodal gradient :func:`smoothed_area_gradient`.
* ``geometry``: :func:`exact_area` of the marching-squares region, :func:`contours`,
  :func:`polygons`.
* ``shapes``: initial designs :func:`circles`, :func:`holes`, :func:`half_plane`,
  :func:`from_polygons`, :func:`from_image`; set operations; :func:`resample`.
* ``separation``: several electrodes kept apart by an insulating gap, :func:`exclude`,
  :func:`separate`, :func:`min_gap`.
* ``features``: what fabrication asks of a design: :func:`features.opening`,
  :func:`features.closing`, :func:`features.open_close` (a minimum width), islands and
  holes with their areas, the wiring of islands to terminals, :func:`features.clean`,
  :func:`features.measure`.
* ``io``: the file format :func:`save_npz` / :func:`load_npz` (keys ``x``, ``y``, ``phi``,
  metres).
* ``bench``: :func:`benchmark` (also ``python -m dea_fenicsx.levelset --n 641``, prints JSON).

Imports: numpy, scikit-fmm, ``dea_fenicsx.forms`` and ``dea_fenicsx.base`` only (no
DOLFINx: the level set knows nothing of the mesh or the state).
"""

from dea_fenicsx.levelset import features
from dea_fenicsx.levelset.area import (
    heaviside,
    heaviside_derivative,
    smoothed_area,
    smoothed_area_gradient,
)
from dea_fenicsx.levelset.bench import benchmark
from dea_fenicsx.levelset.geometry import contours, exact_area, polygons, shift_to_area
from dea_fenicsx.levelset.grid import Grid, LevelSetFileError
from dea_fenicsx.levelset.hj import cfl_time_step, eno2_differences, evolve, hj_step, normal_speed
from dea_fenicsx.levelset.io import load_npz, save_npz
from dea_fenicsx.levelset.reinit import extend_velocity, interface_mask, regularize, reinitialize
from dea_fenicsx.levelset.separation import exclude, min_gap, separate
from dea_fenicsx.levelset.shapes import (
    circles,
    complement,
    from_image,
    from_polygons,
    half_plane,
    holes,
    intersection,
    resample,
    union,
)

__all__ = [
    "Grid",
    "LevelSetFileError",
    "benchmark",
    "cfl_time_step",
    "circles",
    "complement",
    "contours",
    "eno2_differences",
    "evolve",
    "exact_area",
    "exclude",
    "features",
    "shift_to_area",
    "extend_velocity",
    "from_image",
    "from_polygons",
    "half_plane",
    "heaviside",
    "heaviside_derivative",
    "hj_step",
    "holes",
    "interface_mask",
    "intersection",
    "min_gap",
    "separate",
    "load_npz",
    "normal_speed",
    "polygons",
    "regularize",
    "reinitialize",
    "resample",
    "save_npz",
    "smoothed_area",
    "smoothed_area_gradient",
    "union",
]
