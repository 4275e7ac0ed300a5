"""A mask of a membrane clamped at a hole only, its outline free: the frame the mask draws
is the solved state's necked outline (44 x 44 mm for a 40 mm disk prestretched 2 x at its
hole, not the frame's 80 x 80), so its bounding box tells neither configuration. The mask
records its configuration in the DXF header (``mask.CONFIGURATION_VAR``) and the reader
takes it where the clamped hole lies on the frame's edge; before, every sharp check of
such a run failed ("the frame's extent 44.3629 x 44.3283 mm is neither ...")."""

from __future__ import annotations

import logging

import ezdxf
import numpy as np
import pytest
import shapely
from conftest import Told
from mpi4py import MPI

from dea_fenicsx import config, levelset
from dea_fenicsx.app import mask, maskcheck
from dea_fenicsx.optim.analysis import Problem, design_grid

RING = {
    "name": "ring",
    "membrane": {
        "shape": "circle",
        "radius_mm": 20.0,
        "holes": [{"center_mm": [0.0, 0.0], "radius_mm": 5.0}],
        "clamped": ["holes"],
        "prestretch": 2.0,
    },
    "targets": [{"point_mm": [12.0, 0.0], "direction": [1.0, 0.0]}],
    "design": {"intuitive": "half-plane", "point_mm": [0.0, 0.0], "normal": [1.0, 0.0]},
    "mesh": {"n": 16},
    "levelset": {"grid": 33},
}


@pytest.fixture(scope="module")
def ring(tmp_path_factory):
    """The configuration, its solved prestretch map, the half-plane's prestretched mask
    written as a DXF (the electrode on the right half) and the smoothed design's objective (mm)."""
    cfg = config.from_dict(RING)
    problem = Problem.build(cfg)
    forward = mask.prestretch_map(problem.state)
    grid = design_grid(cfg)
    # the right half, the target's: it moves it 0.05 mm (the left half 0.001 mm)
    phi = levelset.half_plane(grid, (0.0, 0.0), (-1.0, 0.0))
    problem.solve(phi, warm=False)
    smoothed = float(np.sum(problem.state.directional_displacements())) * 1e3
    drawn = mask.electrode_mask(grid, phi, cfg, "prestretched", mapping=forward)
    folder = tmp_path_factory.mktemp("ring") if MPI.COMM_WORLD.rank == 0 else None
    folder = MPI.COMM_WORLD.bcast(folder)
    path = folder / "mask.dxf"
    if MPI.COMM_WORLD.rank == 0:
        mask.write_dxf(drawn, path)
    MPI.COMM_WORLD.barrier()
    return cfg, forward, path, smoothed


def _rewritten(path, out, header: str | None, scale: float = 1.0):
    """``path`` saved as ``out`` with the header's configuration ``header`` (None: without
    it, as a CAD program's drawing) and its polylines scaled by ``scale``."""
    doc = ezdxf.readfile(str(path))
    doc.header.custom_vars.clear()
    if header is not None:
        doc.header.custom_vars.append(mask.CONFIGURATION_VAR, header)
    for e in doc.modelspace().query("LWPOLYLINE"):
        e.set_points([(x * scale, y * scale) for x, y, *_ in e.get_points()])
    doc.saveas(out)
    return out


@pytest.mark.mpi
def test_the_free_outline_mask_reads_back_prestretched(ring):
    cfg, _, path, _ = ring
    back = maskcheck.read(path, cfg)
    assert back.configuration == "prestretched"
    width = np.ptp(np.asarray(back.membrane.exterior.coords), axis=0)
    assert np.all(width < 0.6 * 80.0)  # the necked outline, far inside the frame's box
    hole = shapely.Polygon(back.membrane.interiors[0])
    assert hole.area == pytest.approx(np.pi * 10.0**2, rel=1e-3)  # the clamp's 2 x


def test_a_mask_without_the_record_is_refused_naming_the_clamped_parts(ring, tmp_path):
    cfg, _, path, _ = ring
    bare = _rewritten(path, tmp_path / "cad.dxf", None)
    with pytest.raises(
        ValueError, match="records no configuration .* clamped parts \\(hole0\\) do not fix"
    ):
        maskcheck.read(bare, cfg)
    # recorded, but another membrane's: its hole 5 % larger than the clamp's
    other = _rewritten(path, tmp_path / "other.dxf", "prestretched", 1.05)
    with pytest.raises(ValueError, match="the prestretched configuration the file records"):
        maskcheck.read(other, cfg)


@pytest.mark.mpi
def test_the_sharp_check_of_the_free_outline_mask(ring):
    """Scored like ``optimize`` scores it: the mask's points off the mesh's image of the
    curved free edge (its facets' chords) go onto it untold, and the value is the
    smoothed design's to the smoothing's difference."""
    cfg, forward, path, smoothed = ring
    told = Told()
    logging.getLogger(maskcheck.__name__).addHandler(told)
    try:
        out = maskcheck.score_file(cfg, path, MPI.COMM_WORLD, forward)
    finally:
        logging.getLogger(maskcheck.__name__).removeHandler(told)
    assert "beyond" not in told.text
    assert out["mask_check"]["configuration"] == "prestretched"
    assert out["mask_check"]["islands"] == 1 and out["mask_check"]["pass"]
    assert out["objective_mm"] == pytest.approx(smoothed, rel=0.02)
