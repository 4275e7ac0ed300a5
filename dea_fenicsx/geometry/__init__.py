"""The membrane description: the one place that knows where the membrane is.

Outline (square, rectangle, circle, polygon, or a DXF's closed polylines), holes, the
boundary parts with their names and which are clamped, the frame's prestretch, the bodies
glued to the membrane (``bodies``); queries
(bounding box, area, point test, distance to the boundary). SI units (metres).

Imports: numpy, shapely and ezdxf (inside the DXF functions) only; the lowest layer, so
that the meshes, the configuration and everything above ask the same description.
"""

from dea_fenicsx.geometry.bodies import Body, body_at, body_from_dict, check_bodies, membrane_region
from dea_fenicsx.geometry.dxf import read_outline, read_rings, write_outline
from dea_fenicsx.geometry.membrane import (
    SHAPES,
    SIDES,
    BoundaryPart,
    GeometryError,
    Membrane,
    Ring,
    circle,
    from_dict,
    hole_ring,
    make,
    polygon,
    rectangle,
    select,
    square,
    terminal_curves,
)

__all__ = [
    "Body",
    "body_at",
    "body_from_dict",
    "check_bodies",
    "membrane_region",
    "SHAPES",
    "SIDES",
    "BoundaryPart",
    "GeometryError",
    "Membrane",
    "Ring",
    "circle",
    "from_dict",
    "hole_ring",
    "make",
    "polygon",
    "read_outline",
    "read_rings",
    "rectangle",
    "select",
    "square",
    "terminal_curves",
    "write_outline",
]
