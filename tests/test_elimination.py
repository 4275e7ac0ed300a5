"""The elimination of the crossed mesh's square centres (``elimination.NodeElimination``)."""

import dolfinx.mesh
import numpy as np
import pytest
from conftest import loaded_state
from mpi4py import MPI
from petsc4py import PETSc

from dea_fenicsx.linalg.elimination import NodeElimination
from dea_fenicsx.state import MembraneState

pytestmark = pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="one rank only")


def _state(diagonal: str, n: int = 6) -> MembraneState:
    return loaded_state(diagonal, n)


@pytest.mark.parametrize(("diagonal", "n"), [("crossed", 6), ("left/right", 12)])
def test_nodes_of_four_neighbours_are_eliminated_exactly(diagonal, n):
    """The crossed mesh's square centres (one per square), and the union-jack mesh's
    vertices without diagonals, have 4 neighbours and none of them among each other: they
    are eliminated, and the solve through the Schur complement on the rest solves
    ``S x = r``."""
    st = _state(diagonal, n)
    cpc = st.condensed
    nodes = cpc.nodes
    assert nodes is not None
    # the vertices of 4 edges off the frame, from the mesh's own topology
    mesh = st.mesh
    mesh.topology.create_connectivity(0, 1)
    degree = np.diff(mesh.topology.connectivity(0, 1).offsets)
    frame = np.zeros(degree.size, dtype=bool)
    frame[dolfinx.mesh.locate_entities_boundary(mesh, 0, lambda x: np.full(x.shape[1], True))] = (
        True
    )
    expected = np.count_nonzero((degree == 4) & ~frame)
    assert nodes.eliminated.shape == (expected, 2)
    if diagonal == "crossed":
        assert expected == n * n
        assert nodes.S.getSize() == (2 * (n + 1) ** 2,) * 2
    r = np.random.default_rng(2).standard_normal(cpc.S.getSize()[0])
    x = np.zeros_like(r)
    nodes.solve(cpc.ksp, r, x)
    xv, rv = cpc.S.createVecRight(), cpc.S.createVecLeft()
    xv.setArray(x)
    cpc.S.mult(xv, rv)
    assert np.abs(rv.getArray() - r).max() <= 1e-11 * np.abs(r).max()


def test_the_condensed_solve_is_the_same_with_and_without_the_elimination():
    """``K x = b`` by the condensation with the centres eliminated is the plain one's."""
    st = _state("crossed")
    ksp = st.snes.getKSP()
    b = st.A.createVecLeft()
    b.setArray(np.random.default_rng(6).standard_normal(b.getLocalSize()))
    x = b.duplicate()
    ksp.solve(b, x)
    assert st.condensed.nodes is not None
    r = b.duplicate()
    st.A.mult(x, r)
    r.axpy(-1.0, b)
    assert r.norm() <= 1e-11 * b.norm()
    plain = PETSc.KSP().create(st.comm)
    plain.setOperators(st.A)
    plain.setType("preonly")
    plain.getPC().setType("lu")
    plain.getPC().setFactorSolverType("mumps")
    y = b.duplicate()
    plain.solve(b, y)
    y.axpy(-1.0, x)
    assert y.norm() <= 1e-10 * x.norm()


def test_right_diagonals_have_nothing_to_eliminate():
    """Every free vertex of the 'right' mesh has 6 neighbours; at n = 6 the union-jack
    mesh's few such vertices are too few to be worth a second elimination."""
    assert _state("right", 12).condensed.nodes is None
    assert _state("left/right", 6).condensed.nodes is None


def test_elimination_refuses_coupled_nodes_and_other_block_sizes():
    st = _state("crossed", 4)
    ptr, idx = st.condensed._arrays.s_pattern
    nodes = st.condensed.nodes.eliminated
    # a centre and a corner it couples to: not an independent set
    corner = idx[ptr[nodes[0, 0]] : ptr[nodes[0, 0] + 1]]
    corner = corner[~np.isin(corner, nodes)][:2]
    with pytest.raises(ValueError, match="coupled|neighbours"):
        NodeElimination(ptr, idx, np.vstack([nodes[:1], corner[None, :]]))
    with pytest.raises(ValueError, match="2 dofs"):
        NodeElimination(ptr, idx, nodes[:, :1])


def test_eliminate_nodes_false_leaves_the_ordering_to_cholmod():
    """``solver.eliminate_nodes = false``: no elimination, the same state to round-off."""
    from dea_fenicsx import config
    from dea_fenicsx.meshes import MembraneMeshParams, square_membrane

    objectives = {}
    for eliminate in (True, False):
        cfg = config.load("case1", overrides={"mesh.n": 12, "solver.eliminate_nodes": eliminate})
        params = MembraneMeshParams(n=12, structured=True, diagonal="crossed")
        data = square_membrane(MPI.COMM_WORLD, params)
        st = MembraneState(cfg, data)
        st.set_design_values(-st.Q.tabulate_dof_coordinates()[:, 0])  # the left half
        st.solve()
        assert (st.condensed.nodes is not None) == eliminate
        objectives[eliminate] = st.objective()
    assert objectives[False] == pytest.approx(objectives[True], rel=1e-9)
