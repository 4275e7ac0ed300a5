"""The mesh of a configuration's membrane other than today's square, and its clamped facets.

Today's square without bodies (``Config.is_default_square``) keeps its own builder
(``meshes.square_membrane``, in ``optim.analysis``); every other description is meshed by
``meshes.outline_membrane``: structured where it fits (an axis-parallel rectangle without
holes, with ``mesh.structured``), gmsh otherwise, ``mesh.n`` elements across the larger
side of the membrane's bounding box, the glued bodies as their own cell groups (gmsh).
"""

from __future__ import annotations

import numpy as np
from mpi4py import MPI

from dea_fenicsx.config import Config
from dea_fenicsx.meshes import MeshData, OutlineMeshParams, clamped_facets, outline_membrane

#: The facet group of the square's builders that the frame holds (its whole outline).
FRAME = "frame"


def element_size(cfg: Config) -> float:
    """Element size (m): ``mesh.n`` elements across the bounding box's larger side."""
    x0, y0, x1, y1 = cfg.membrane.bounds
    return max(x1 - x0, y1 - y0) / cfg.mesh_n


def outline_params(cfg: Config) -> OutlineMeshParams:
    """The outline mesh's parameters of a configuration (see the module)."""
    draft = OutlineMeshParams(cfg.membrane, element_size(cfg), cfg.cell_type)
    # bodies are meshed as their own cell groups: gmsh follows their outlines
    structured = cfg.structured and draft.fits_structured and not cfg.bodies
    return OutlineMeshParams(
        cfg.membrane,
        draft.size,
        cfg.cell_type,
        structured=structured,
        diagonal=cfg.diagonal,
        # a curved boundary follows the circle at P2 (structured meshes are affine)
        degree=1 if structured else cfg.degree,
        bodies=tuple(b.ring for b in cfg.bodies),
    )


def outline_mesh(cfg: Config, comm: MPI.Comm = MPI.COMM_WORLD) -> MeshData:
    """The mesh of ``cfg.membrane`` with a facet group per boundary part."""
    return outline_membrane(comm, outline_params(cfg))


def frame_facets(cfg: Config, data: MeshData) -> np.ndarray:
    """Local facets (ghosts included) the frame holds: the square builders' group
    ``frame``, else the membrane's clamped parts (free parts stay traction free)."""
    if FRAME in data.names:
        return data.facets(FRAME)
    return clamped_facets(data, cfg.membrane)
