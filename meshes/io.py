"""Reading and writing :class:`MeshData` (mesh, cell/facet tags and physical names).

* ``.xdmf``: DOLFINx :class:`~dolfinx.io.XDMFFile` (parallel I/O, HDF5 side file). The
  names are stored as the XDMF information ``"physical_names"`` (JSON).
* any other suffix (``.msh``, ``.vtu``, ...): meshio, on rank 0. The mesh is gathered to
  rank 0 in its input numbering, written with cell data ``"gmsh:physical"`` (and
  ``"gmsh:geometrical"``) and the names as meshio ``field_data`` (``$PhysicalNames`` in
  ``.msh``, written as MSH 2.2). Reading distributes the mesh again. Formats that do not
  keep ``field_data`` (e.g. ``.vtu``) lose the names on reading; the tags survive.
"""

from __future__ import annotations

import json
from pathlib import Path

import dolfinx
import dolfinx.cpp
import dolfinx.io
import dolfinx.mesh
import numpy as np
from mpi4py import MPI

from .membrane import MeshData

__all__ = ["read_mesh", "write_mesh"]

_NAMES_KEY = "physical_names"
_TAG_KEY = "gmsh:physical"

# (dolfinx cell name, number of nodes) <-> meshio cell type and gmsh element id
_MESHIO = {
    ("triangle", 3): ("triangle", 2),
    ("triangle", 6): ("triangle6", 9),
    ("quadrilateral", 4): ("quad", 3),
    ("quadrilateral", 9): ("quad9", 10),
    ("interval", 2): ("line", 1),
    ("interval", 3): ("line3", 8),
}
_FROM_MESHIO = {v[0]: (k[0], k[1], v[1]) for k, v in _MESHIO.items()}
# second-order cells (VTK node order): local vertex pair of each edge -> local midside node
_EDGE_MIDS = {
    "triangle6": {(0, 1): 3, (1, 2): 4, (0, 2): 5},
    "quad9": {(0, 1): 4, (1, 2): 5, (2, 3): 6, (0, 3): 7},
}


def _complete_facets(ctype: str, cells: np.ndarray, facets: np.ndarray) -> np.ndarray:
    """Facets (k, 2) given by their vertices -> (k, 3) with the midside node (VTK order)."""
    if ctype not in _EDGE_MIDS or facets.shape[1] != 2:
        return facets
    edge_mid = {}
    for (a, b), mid in _EDGE_MIDS[ctype].items():
        for va, vb, vm in zip(cells[:, a], cells[:, b], cells[:, mid], strict=True):
            edge_mid[(min(va, vb), max(va, vb))] = vm
    mids = [edge_mid[(min(a, b), max(a, b))] for a, b in facets]
    return np.column_stack([facets, np.asarray(mids, dtype=facets.dtype)])


def write_mesh(path, data: MeshData) -> None:
    """Write ``data`` to ``path`` (collective). See the module docstring for the formats."""
    path = Path(path)
    if path.suffix.lower() == ".xdmf":
        _write_xdmf(path, data)
    else:
        _write_meshio(path, data)


def read_mesh(path, comm: MPI.Comm = MPI.COMM_WORLD) -> MeshData:
    """Read a mesh written by :func:`write_mesh` (or any meshio mesh of triangles/quads)."""
    path = Path(path)
    if path.suffix.lower() == ".xdmf":
        return _read_xdmf(path, comm)
    return _read_meshio(path, comm)


# --------------------------------------------------------------------------- XDMF


def _write_xdmf(path: Path, data: MeshData) -> None:
    mesh = data.mesh
    tdim = mesh.topology.dim
    mesh.topology.create_connectivity(tdim - 1, tdim)
    name = mesh.name or "mesh"
    geometry = f"/Xdmf/Domain/Grid[@Name='{name}']/Geometry"
    with dolfinx.io.XDMFFile(mesh.comm, str(path), "w") as xdmf:
        xdmf.write_mesh(mesh)
        for tags, label in ((data.cell_tags, "cell_tags"), (data.facet_tags, "facet_tags")):
            if tags is not None:
                tags.name = label
                xdmf.write_meshtags(tags, geometry_xpath=geometry)
        xdmf.write_information(_NAMES_KEY, json.dumps({"mesh": name, "names": data.names}))


def _read_xdmf(path: Path, comm: MPI.Comm) -> MeshData:
    with dolfinx.io.XDMFFile(comm, str(path), "r") as xdmf:
        info = json.loads(xdmf.read_information(_NAMES_KEY))
        mesh = xdmf.read_mesh(name=info["mesh"])
        tdim = mesh.topology.dim
        mesh.topology.create_connectivity(tdim - 1, tdim)
        tags = {}
        for label in ("cell_tags", "facet_tags"):
            try:
                raw = xdmf.read_meshtags(mesh, label)
            except RuntimeError:
                continue
            tags[label] = dolfinx.mesh.meshtags(
                mesh, raw.dim, np.asarray(raw.indices, np.int32), np.asarray(raw.values, np.int32)
            )
            tags[label].name = label
    if "facet_tags" not in tags:
        tags["facet_tags"] = _empty_tags(mesh, tdim - 1, "facet_tags")
    names = {k: (int(v[0]), int(v[1])) for k, v in info["names"].items()}
    return MeshData(
        mesh,
        tags.get("cell_tags"),
        tags["facet_tags"],
        names,
        {"builder": "xdmf", "path": str(path)},
    )


def _empty_tags(mesh, dim: int, name: str):
    tags = dolfinx.mesh.meshtags(mesh, dim, np.zeros(0, np.int32), np.zeros(0, np.int32))
    tags.name = name
    return tags


# --------------------------------------------------------------------------- meshio


def _gather(comm: MPI.Comm, arr: np.ndarray) -> np.ndarray | None:
    parts = comm.gather(arr, root=0)
    return np.concatenate(parts) if comm.rank == 0 else None


def _tag_values(tags, dim_indices: np.ndarray) -> np.ndarray:
    """Tag value of each entity in ``dim_indices`` (0 where untagged)."""
    values = np.zeros(len(dim_indices), dtype=np.int32)
    if tags is not None and len(tags.indices):
        pos = np.searchsorted(tags.indices, dim_indices)
        pos = np.minimum(pos, len(tags.indices) - 1)
        hit = tags.indices[pos] == dim_indices
        values[hit] = tags.values[pos[hit]]
    return values


def _write_meshio(path: Path, data: MeshData) -> None:
    import meshio

    mesh = data.mesh
    comm = mesh.comm
    tdim = mesh.topology.dim
    gdim = mesh.geometry.dim
    cell_name = mesh.topology.cell_type.name
    gidx = np.asarray(mesh.geometry.input_global_indices, dtype=np.int64)
    x = mesh.geometry.x[:, :gdim]
    n_owned = mesh.topology.index_map(tdim).size_local
    dofmap = mesh.geometry.dofmap.array.reshape(-1, mesh.geometry.dofmap.offsets[1])
    nodes_per_cell = dofmap.shape[1]
    ctype, _ = _MESHIO[(cell_name, nodes_per_cell)]
    vtk_from_dolfinx = np.argsort(dolfinx.cpp.io.perm_vtk(mesh.topology.cell_type, nodes_per_cell))
    owned = np.arange(n_owned, dtype=np.int32)
    cells = gidx[dofmap[:n_owned]][:, vtk_from_dolfinx]
    cell_values = _tag_values(data.cell_tags, owned)

    mesh.topology.create_connectivity(tdim - 1, tdim)
    ft = data.facet_tags
    facet_idx = np.asarray(ft.indices, dtype=np.int32) if ft is not None else np.zeros(0, np.int32)
    facet_values = np.asarray(ft.values, dtype=np.int32) if ft is not None else facet_idx
    facet_nodes = dolfinx.cpp.mesh.entities_to_geometry(mesh._mesh, tdim - 1, facet_idx, False)
    facet_nodes = gidx[np.asarray(facet_nodes, dtype=np.int64).reshape(len(facet_idx), -1)]

    all_x = _gather(comm, x)
    all_gidx = _gather(comm, gidx)
    all_cells = _gather(comm, cells)
    all_cell_values = _gather(comm, cell_values)
    all_facets = _gather(comm, facet_nodes)
    all_facet_values = _gather(comm, facet_values)
    if comm.rank == 0:
        uniq, first = np.unique(all_gidx, return_index=True)
        points = all_x[first]

        def renumber(conn):
            return np.searchsorted(uniq, conn)

        blocks = [(ctype, renumber(all_cells))]
        values = [all_cell_values]
        if len(all_facets):
            # facets on process boundaries are tagged on both sides: keep one copy
            _, keep = np.unique(np.sort(all_facets, axis=1), axis=0, return_index=True)
            keep = np.sort(keep)
            facets = _complete_facets(ctype, all_cells, all_facets[keep])
            ftype, _ = _MESHIO[("interval", facets.shape[1])]
            blocks.append((ftype, renumber(facets)))
            values.append(all_facet_values[keep])
        field_data = {k: np.array([tag, dim]) for k, (dim, tag) in data.names.items()}
        out = meshio.Mesh(
            points,
            blocks,
            cell_data={_TAG_KEY: values, "gmsh:geometrical": values},
            field_data=field_data,
        )
        if path.suffix.lower() == ".msh":
            out.write(str(path), file_format="gmsh22", binary=False)
        else:
            if out.points.shape[1] == 2:  # VTK formats want 3-D points
                out.points = np.column_stack([out.points, np.zeros(len(out.points))])
            out.write(str(path))
    comm.barrier()


def _read_meshio(path: Path, comm: MPI.Comm) -> MeshData:
    import meshio

    header = None
    if comm.rank == 0:
        try:
            cells, cell_values, facets, facet_values, x, header = _load_meshio(meshio, path)
        except Exception as exc:  # noqa: BLE001 (re-raised on every rank below)
            header = f"{type(exc).__name__}: {exc}"
    header = comm.bcast(header, root=0)
    if isinstance(header, str):
        raise RuntimeError(f"reading {path} failed on rank 0: {header}")
    gmsh_id, nnodes, nfacet, gdim, names, has_tags = header
    if comm.rank != 0:
        cells = np.zeros((0, nnodes), np.int64)
        cell_values = np.zeros(0, np.int32)
        facets = np.zeros((0, nfacet), np.int64)
        facet_values = np.zeros(0, np.int32)
        x = np.zeros((0, gdim))
    from dolfinx.io import gmshio  # here, not at the top: it imports gmsh (0.6 s)

    domain = gmshio.ufl_mesh(gmsh_id, gdim)
    cell_type = dolfinx.cpp.mesh.to_type(str(domain.ufl_cell()))
    cells = cells[:, dolfinx.cpp.io.perm_vtk(cell_type, nnodes)]
    facets = facets[:, dolfinx.cpp.io.perm_vtk(dolfinx.mesh.CellType.interval, nfacet)]
    mesh = dolfinx.mesh.create_mesh(comm, cells, x, domain)
    mesh.name = "mesh"
    tdim = mesh.topology.dim
    cell_tags = None
    if has_tags:
        ents, vals = dolfinx.cpp.io.distribute_entity_data(mesh._mesh, tdim, cells, cell_values)
        mesh.topology.create_connectivity(tdim, 0)
        cell_tags = dolfinx.mesh.meshtags_from_entities(
            mesh, tdim, dolfinx.cpp.graph.AdjacencyList_int32(ents), vals.astype(np.int32)
        )
        cell_tags.name = "cell_tags"
    ents, vals = dolfinx.cpp.io.distribute_entity_data(mesh._mesh, tdim - 1, facets, facet_values)
    mesh.topology.create_connectivity(tdim - 1, tdim)
    mesh.topology.create_connectivity(tdim - 1, 0)
    facet_tags = dolfinx.mesh.meshtags_from_entities(
        mesh, tdim - 1, dolfinx.cpp.graph.AdjacencyList_int32(ents), vals.astype(np.int32)
    )
    facet_tags.name = "facet_tags"
    return MeshData(mesh, cell_tags, facet_tags, names, {"builder": "meshio", "path": str(path)})


def _load_meshio(meshio, path: Path):
    """Rank-0 part of :func:`_read_meshio`: arrays in VTK order and the header."""
    m = meshio.read(str(path))
    kinds = [(b.type, _FROM_MESHIO.get(b.type)) for b in m.cells]
    cell_blocks = [i for i, (_, k) in enumerate(kinds) if k and k[0] != "interval"]
    facet_blocks = [i for i, (_, k) in enumerate(kinds) if k and k[0] == "interval"]
    types = {m.cells[i].type for i in cell_blocks}
    if len(types) != 1:
        raise ValueError(f"{path}: need exactly one 2-D cell type, found {sorted(types)}")
    (ctype,) = types
    _, nnodes, gmsh_id = _FROM_MESHIO[ctype]
    tag_data = m.cell_data.get(_TAG_KEY)

    def block_values(i):
        if tag_data is None:
            return np.zeros(len(m.cells[i].data), np.int32)
        return np.asarray(tag_data[i], dtype=np.int32)

    cells = np.concatenate([m.cells[i].data for i in cell_blocks]).astype(np.int64)
    cell_values = np.concatenate([block_values(i) for i in cell_blocks])
    if facet_blocks:
        nf = {m.cells[i].data.shape[1] for i in facet_blocks}
        if len(nf) != 1:
            raise ValueError(f"{path}: mixed facet types {sorted(nf)}")
        facets = np.concatenate([m.cells[i].data for i in facet_blocks]).astype(np.int64)
        facets = _complete_facets(ctype, cells, facets)
        facet_values = np.concatenate([block_values(i) for i in facet_blocks])
    else:
        facets = np.zeros((0, 3 if ctype in _EDGE_MIDS else 2), np.int64)
        facet_values = np.zeros(0, np.int32)
    gdim = 2 if np.allclose(m.points[:, 2:], 0.0) else m.points.shape[1]
    x = np.ascontiguousarray(m.points[:, :gdim], dtype=np.float64)
    names = {k: (int(v[1]), int(v[0])) for k, v in m.field_data.items()}
    header = (gmsh_id, nnodes, facets.shape[1], gdim, names, tag_data is not None)
    return cells, cell_values, facets, facet_values, x, header
