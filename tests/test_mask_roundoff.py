"""A design a round-off apart draws the same mask to round-off (``polylines.repair``).

A run on one rank and on two gives level sets 1e-14 apart (relative) and a drawing 1e-11 mm
apart; the repair's overlays of its changes with the drawing, in floating point, drew a
needle out and back along an edge the two share, or a hole touching the outline along it,
for one and not the other, and the seams' cleaning around it, or the dropping of it, set
the two masks 1.3e-2 mm^2 of repair and 2 vertices apart (a 60 x 30 mm rectangle
prestretched by 1.5 x 2.5 after 10 iterations). The designs here are a rectangle's
periodic patterns whose repair widens necks and cuts spurs; each, with its level set
perturbed by 1e-13 (relative, fixed seed), draws the same vertex counts and the same
repaired area to 1e-9.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dea_fenicsx import config
from dea_fenicsx.app import mask
from dea_fenicsx.optim.analysis import design_grid

RECT = """
name = "rect"
[membrane]
shape = "rectangle"
width_mm = 60.0
height_mm = 30.0
clamped = ["top", "bottom"]
prestretch = [1.5, 2.5]
[[targets]]
point_mm = [10.0, 0.0]
direction = [1.0, 0.0]
"""


@pytest.fixture(scope="module")
def cfg(tmp_path_factory):
    path = tmp_path_factory.mktemp("roundoff") / "rect.toml"
    path.write_text(RECT)
    return config.replace(config.load(path), mesh_n=16)


@pytest.mark.parametrize("a, b, c", [(420.0, 470.0, 0.5), (550.0, 470.0, 0.2)])
def test_a_design_a_round_off_apart_draws_the_same_mask(cfg, a, b, c):
    grid = design_grid(cfg)
    phi = np.sin(a * grid.X + 0.3) * np.sin(b * grid.Y + 0.1) + c * np.cos(0.35 * a * grid.X)
    phi -= 0.1
    drawn = mask.electrode_mask(grid, phi, cfg)
    assert drawn.repaired_mm2 > 0.1  # repaired: parts and gaps of the drawing changed
    rng = np.random.default_rng(3)
    for _ in range(5):
        noisy = phi * (1.0 + 1e-13 * rng.standard_normal(phi.shape))
        again = mask.electrode_mask(grid, noisy, cfg)
        assert [len(r) for r in again.rings] == [len(r) for r in drawn.rings]
        assert again.repaired_mm2 == pytest.approx(drawn.repaired_mm2, rel=1e-9)


def test_a_repair_among_several_electrodes_names_the_electrode():
    """The positioner's electrodes drawn with a periodic pattern the repair widens: each
    mask carries its electrode's name and its repair's message says it (all read 'mask
    (prestretched): repaired' before, whichever electrode it was)."""
    import logging

    from dea_fenicsx.app import polylines

    cfg = config.replace(config.load("positioner"), mesh_n=16)
    grid = design_grid(cfg)
    phi = np.sin(1200.0 * grid.X + 0.3) * np.sin(1300.0 * grid.Y + 0.1)
    phi += 0.3 * np.cos(420.0 * grid.X) - 0.1
    lines = []

    class Lines(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            lines.append(record.getMessage())

    handler = Lines(logging.INFO)
    logger = logging.getLogger(polylines.__name__)
    level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        masks = mask.electrode_masks(grid, [phi, -phi], cfg)
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)
    assert [m.name for m in masks.values()] == ["A", "B"]
    assert all(m.repaired_mm2 > 10.0 for m in masks.values())  # 31 and 14 mm^2
    repaired = [line for line in lines if "repaired" in line]
    assert [line.split(":")[0] for line in repaired] == [
        "mask 'A' (prestretched)",
        "mask 'B' (prestretched)",
    ], lines


@pytest.mark.mpi
def test_the_pure_shear_strips_mask_is_drawn_alike_on_one_rank_and_two():
    """The strip's intuitive mask at 20 x 20, drawn with its solved prestretch: the map's
    round-off between rank counts (1e-15 mm) made GEOS's opening find a narrow gap at a
    frame corner on two ranks only (repaired 0.27 mm^2; the sharp value 0.93961 against
    0.94031 mm). Drawn to a nanometre (``mask.MM_DECIMALS``), the two are one drawing."""
    from mpi4py import MPI

    from dea_fenicsx.optim.analysis import Problem

    cfg = config.replace(config.load("pure-shear"), mesh_n=20)
    comms = (MPI.COMM_WORLD,) + ((MPI.COMM_SELF,) if MPI.COMM_WORLD.size > 1 else ())
    drawn = []
    for comm in comms:
        problem = Problem.build(cfg, comm)
        forward = mask.prestretch_map(problem.state)
        drawn.append(mask.electrode_mask(problem.grid, problem.intuitive(), cfg, mapping=forward))
    first, last = drawn[0], drawn[-1]
    assert first.repaired_mm2 == last.repaired_mm2
    assert [len(r) for r in first.rings] == [len(r) for r in last.rings]
    for a, b in zip(first.rings, last.rings, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)


@pytest.mark.mpi
def test_a_rectangles_intuitive_mask_scores_alike_on_one_rank_and_two(tmp_path):
    """The free-sided rectangle's intuitive mask at 16 x 16, read back and mapped to the
    reference configuration by the inverse of its solved prestretch: that inverse's
    round-off between rank counts (1e-15 m) changed gmsh's conforming mesh (746 against
    744 cells, the sharp value 2e-5 apart). Mapped back to a nanometre, one mesh."""
    from mpi4py import MPI

    from dea_fenicsx.app import maskcheck
    from dea_fenicsx.optim.analysis import Problem

    world = MPI.COMM_WORLD
    path = Path(world.bcast(str(tmp_path / "rect.toml"), root=0))
    if world.rank == 0:
        path.write_text(RECT)
    world.barrier()
    cfg = config.replace(config.load(path), mesh_n=16)
    comms = (world,) + ((MPI.COMM_SELF,) if world.size > 1 else ())
    scored = []
    for comm in comms:
        problem = Problem.build(cfg, comm)
        folder = path.parent / f"n{comm.size}_{world.rank * (comm.size == 1)}"
        if comm.rank == 0:
            folder.mkdir(exist_ok=True)
        comm.barrier()
        scored.append(maskcheck.score_design(problem, folder, problem.intuitive(), "mask"))
    first, last = scored[0], scored[-1]
    assert first["cells"] == last["cells"]
    assert first["objective_mm"] == pytest.approx(last["objective_mm"], rel=1e-12)
