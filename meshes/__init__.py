"""Mesh builders of the membrane (gmsh on rank 0, distributed by DOLFINx): the framed square
(``membrane``), any membrane description with its named boundary parts and glued bodies
(``outline``), and meshes conforming to electrode boundaries on either (``conforming``)."""

from .conforming import (
    ConformingMeshParams,
    conforming_membrane,
    conforming_mesh,
    conforming_meshes,
)
from .io import read_mesh, write_mesh
from .membrane import (
    ELECTRODE,
    FRAME,
    INTERFACE,
    MEMBRANE,
    PASSIVE,
    MembraneMeshParams,
    MeshData,
    MeshGenerationError,
    square_membrane,
)
from .outline import (
    FIRST_BODY_TAG,
    OutlineMeshParams,
    add_bodies,
    body_group,
    clamped_facets,
    outline_membrane,
)

__all__ = [
    "ELECTRODE",
    "FIRST_BODY_TAG",
    "FRAME",
    "INTERFACE",
    "MEMBRANE",
    "PASSIVE",
    "add_bodies",
    "body_group",
    "ConformingMeshParams",
    "MembraneMeshParams",
    "MeshData",
    "MeshGenerationError",
    "OutlineMeshParams",
    "clamped_facets",
    "conforming_membrane",
    "conforming_mesh",
    "conforming_meshes",
    "outline_membrane",
    "read_mesh",
    "square_membrane",
    "write_mesh",
]
