"""A mesh too coarse for its level-set grid is told before the run: Case I's holes lattice
on the 81 x 81 grid, at 12 x 12 elements, is an electrode area fraction of 0.514 to the
state and 0.457 to the level set (its holes fall between the mesh's nodes), and optimize
ran 15 iterations at J ~ 1e-9 mm to "-100 %" without a word."""

from __future__ import annotations

import logging

import pytest
from conftest import Told
from mpi4py import MPI

from dea_fenicsx import config, levelset
from dea_fenicsx.optim import analysis
from dea_fenicsx.optim.analysis import Problem
from dea_fenicsx.optim.history import initial_design


@pytest.mark.mpi
@pytest.mark.parametrize(
    ("mesh", "grid", "smoothing", "told"),
    [(12, 81, 5e-4, True), (12, 25, 1e-3, False), (40, 81, 5e-4, False)],
)
def test_a_mesh_that_misses_the_design_is_told(mesh, grid, smoothing, told):
    """Told at 12 x 12 with the 81-node grid, not with the 25-node grid the message names
    (the smoothing at least half its spacing), nor at the default 40 x 40."""
    cfg = config.replace(config.load("case1"), mesh_n=mesh, grid_n=grid, smoothing=smoothing)
    problem = Problem.build(cfg)
    phi = initial_design(cfg, problem.grid)
    words = Told()
    logger = logging.getLogger(analysis.__name__)
    logger.addHandler(words)
    try:
        assert analysis.warn_if_unresolved(problem, [phi]) is told
    finally:
        logger.removeHandler(words)
    # the two areas the test compares, independently: the state's integral of the
    # indicator and the marching squares' polygon
    seen = problem.state.area() / cfg.membrane.area
    own = levelset.exact_area(phi, problem.grid) / cfg.membrane.area
    assert (abs(seen - own) > analysis.RESOLVED_AREA) is told
    if told and MPI.COMM_WORLD.rank == 0 and logger.isEnabledFor(logging.WARNING):
        assert f"integrates an electrode area fraction of {seen:.3f}" in words.text
        assert f"--grid {2 * mesh + 1}" in words.text


@pytest.mark.mpi
def test_a_grid_already_matched_to_the_mesh_is_not_named_again():
    """A 50 x 24 mm strip at 16 elements with the 33-node grid (2 mesh.n + 1) is told, and
    the way out is a finer mesh: it was told '--grid 33', the grid it had."""
    raw = {
        "name": "strip",
        "membrane": {"shape": "rectangle", "width_mm": 50.0, "height_mm": 24.0},
        "targets": [{"point_mm": [20.0, 0.0], "direction": [1.0, 0.0]}],
        "mesh": {"n": 16},
        "levelset": {"grid": 33},
        "optimization": {"area_fraction": 0.3},
    }
    cfg = config.from_dict(raw)
    problem = Problem.build(cfg)
    words = Told()
    logger = logging.getLogger(analysis.__name__)
    logger.addHandler(words)
    try:
        assert analysis.warn_if_unresolved(problem, [initial_design(cfg, problem.grid)])
    finally:
        logger.removeHandler(words)
    if MPI.COMM_WORLD.rank == 0 and logger.isEnabledFor(logging.WARNING):
        assert "--grid" not in words.text
        assert "a finer mesh (the grid's 33 nodes are already at most 2 mesh.n + 1)" in words.text


def test_a_new_run_warns_once_from_its_start():
    """The optimiser tells it as a new run starts (its first phase's design), the run's own
    Designs: not a resumed or a carried level's start."""
    from dea_fenicsx.optim.optimizer import Optimizer

    cfg = config.replace(config.load("case1"), mesh_n=12, grid_n=81, smoothing=5e-4)
    words = Told()
    logger = logging.getLogger(analysis.__name__)
    logger.addHandler(words)
    try:
        Optimizer(Problem.build(cfg)).run(max_iter=1)
    finally:
        logger.removeHandler(words)
    if logger.isEnabledFor(logging.WARNING):
        assert sum("does not resolve the design" in m for m in words.messages) == 1
