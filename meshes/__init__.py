"""Mesh builders for the framed square membrane (gmsh on rank 0, distributed by DOLFINx)."""

from .io import read_mesh, write_mesh
from .membrane import (
    ELECTRODE,
    FRAME,
    INTERFACE,
    MEMBRANE,
    PASSIVE,
    MembraneMeshParams,
    MeshData,
    conforming_membrane,
    square_membrane,
)

__all__ = [
    "ELECTRODE",
    "FRAME",
    "INTERFACE",
    "MEMBRANE",
    "PASSIVE",
    "MembraneMeshParams",
    "MeshData",
    "conforming_membrane",
    "read_mesh",
    "square_membrane",
    "write_mesh",
]
