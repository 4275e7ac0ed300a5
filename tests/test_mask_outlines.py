"""The masks of every membrane are scored: a prestretched mask of the circle, of the
pure-shear strip (free edges: the solved prestretch necks) and of the plate case (a glued
body; two electrodes) is read back, mapped back by the inverse of the solved prestretch it
was drawn with, meshed conforming inside the membrane (its bodies) and solved; that value
is the level-set contour's sharp value but for the polylines' smoothing, two ranks as one,
and ``solve --mask`` of an optimize run's mask is the run's ``objective_sharp_mm``."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest
import shapely
from conftest import Told
from mpi4py import MPI

from dea_fenicsx import config
from dea_fenicsx.app import mask, maskcheck
from dea_fenicsx.optim import Optimizer
from dea_fenicsx.optim.analysis import Problem
from dea_fenicsx.optim.verify import conforming_solve, conforming_solve_electrodes

#: Two ranks against one (the serial suite runs the world's solve only).
COMMS = (MPI.COMM_WORLD,) + ((MPI.COMM_SELF,) if MPI.COMM_WORLD.size > 1 else ())

#: Mask against contour. The mask's polygons are the contour's, mapped forward, cleaned of
#: the grid-scale zig-zag (``polylines.clean_mask``: vertices moved by a fraction of a grid
#: spacing) and mapped back: the same region to 0.1 % of its area, meshed by gmsh from other
#: vertices. Two such meshes differ by the discretisation error, which bounds the
#: difference: at these coarse settings the pure-shear strip's intuitive contour moves by
#: 0.18 % from mesh 40 to 80 (0.9493 -> 0.9510 mm; its target sits 0.1 mm inside the free
#: edge). Measured mask against contour here: 2.1e-3 (pure shear), 4e-4 (circle), 8e-4 and
#: 5e-5 (plate, x and y); at the defaults 4.4e-4 (pure shear, intuitive), on the optimised
#: designs 9e-5 (circle), 3.5e-4 (pure shear), 9e-5 (plate). A map back of the strip by
#: the frame's stretch instead of the solved prestretch moves its electrode by up to 4.7 mm
#: (the free edge's necking) and scores 23 % low.
REL = 3e-3


def _small(name: str) -> config.Config:
    cfg = config.load(name)
    n, grid = {"circle": (16, 41), "pure-shear": (40, 81), "plate": (12, 41)}[name]
    return config.replace(cfg, mesh_n=n, grid_n=grid, smoothing=1.5e-3)


def _design(problem: Problem) -> np.ndarray:
    """The intuitive electrode with a disk added off it (a curved edge for the map back)."""
    grid, cfg = problem.grid, problem.cfg
    x0, y0, x1, y1 = cfg.membrane.bounds
    cx, cy = 0.5 * (x0 + x1) + 0.1 * (x1 - x0), 0.5 * (y0 + y1) + 0.15 * (y1 - y0)
    disk = 0.2 * min(x1 - x0, y1 - y0) - np.hypot(grid.X - cx, grid.Y - cy)
    return np.maximum(problem.intuitive(), disk)


def _folder(tmp_path: Path, comm: MPI.Comm) -> Path:
    """A folder of ``comm``'s (its rank 0 writes the mask, every rank reads it): world rank
    0's temporary one, a sub-folder per process for ``COMM_SELF``."""
    world = MPI.COMM_WORLD
    folder = (
        Path(world.bcast(str(tmp_path), root=0)) / f"n{comm.size}_{world.rank * (comm.size == 1)}"
    )
    if comm.rank == 0:
        folder.mkdir(exist_ok=True)
    comm.barrier()
    return folder


@pytest.mark.mpi
@pytest.mark.parametrize("name", ["circle", "pure-shear"])
def test_the_mask_scores_the_contours_sharp_value(name, tmp_path):
    cfg = _small(name)
    values = []
    for comm in COMMS:
        problem = Problem.build(cfg, comm)
        phi = _design(problem)
        folder = _folder(tmp_path, comm)
        scored = maskcheck.score_design(problem, folder, phi, "mask")
        contour = conforming_solve(cfg, problem.grid, phi, comm=comm)
        assert scored["objective_mm"] == pytest.approx(contour["objective_mm"], rel=REL)
        assert scored["electrode_area_fraction"] == pytest.approx(
            contour["electrode_area_fraction"], rel=REL
        )
        assert scored["mask_check"]["configuration"] == "prestretched"
        values.append(scored["objective_mm"])
    assert values[0] == pytest.approx(values[-1], rel=1e-8)


@pytest.mark.mpi
def test_the_plates_mask_scores_the_contours_sharp_value(tmp_path):
    """Two electrodes around a glued plate: every load case, each electrode's check."""
    cfg = _small("plate")
    values = []
    for comm in COMMS:
        optimizer = Optimizer(Problem.build(cfg, comm))
        phis = optimizer.intuitive()
        folder = _folder(tmp_path, comm)
        scored = maskcheck.score_design(optimizer.problem, folder, phis, "mask")
        contour = conforming_solve_electrodes(cfg, optimizer.grid, phis, comm=comm)
        for a, b in zip(scored["load_cases"], contour["load_cases"], strict=True):
            assert a["objective_mm"] == pytest.approx(b["objective_mm"], rel=REL)
        assert set(scored["mask_check"]) == {"A", "B"}
        assert all(c["unwired_islands"]["count"] == 0 for c in scored["mask_check"].values())
        values.append([c["objective_mm"] for c in scored["load_cases"]])
    np.testing.assert_allclose(values[0], values[-1], rtol=1e-8)


@pytest.mark.mpi
def test_the_map_back_inverts_the_solved_prestretch():
    """Points of the pure-shear strip, the free edges' corners included, placed by the
    solved prestretch and mapped back: the reference points to 1e-10 m; the necked edge
    is not where the frame's stretch puts it."""
    problem = Problem.build(_small("pure-shear"))
    forward = mask.prestretch_map(problem.state)
    rng = np.random.default_rng(7)
    X = np.c_[rng.uniform(-0.06, 0.06, 200), rng.uniform(-0.01, 0.01, 200)]
    X = np.vstack([X, [[0.06, 0.0], [0.06, 0.01], [-0.06, -0.01], [0.0, 0.01]]])
    x = forward(X)
    back = maskcheck.invert(forward, x, problem.cfg.stretches)
    np.testing.assert_allclose(back, X, rtol=0, atol=1e-10)
    assert x[-4, 0] < 0.06 - 1e-3  # the middle of the free edge necks by millimetres
    assert not problem.cfg.homogeneous_prestretch and _small("circle").homogeneous_prestretch


@pytest.mark.mpi
def test_points_in_a_hole_go_onto_its_edge():
    """A free hole (3 mm at (-6, 0) mm of the square) opens further on a finer mesh, so a
    mask drawn with a coarser one has points within the hole as this mesh places it: no
    reference point (a ValueError, the command's error, before). Each is put on the hole's
    edge where the edge's image comes closest (against 20 000 mapped points of it), the
    points within the membrane where they belong."""
    from dea_fenicsx.geometry.zones import membrane_polygon
    from dea_fenicsx.state.meshing import element_size

    raw = {
        "name": "holed",
        "membrane": {"holes": [{"center_mm": [-6.0, 0.0], "radius_mm": 3.0}]},
        "targets": [{"point_mm": [8.0, 0.0], "direction": [1.0, 0.0]}],
        "mesh": {"n": 16},
        "levelset": {"grid": 41},
    }
    cfg = config.from_dict(raw)
    forward = mask.prestretch_map(Problem.build(cfg).state)
    rng = np.random.default_rng(3)
    inner = np.c_[rng.uniform(0.0, 0.018, 40), rng.uniform(-0.018, 0.018, 40)]
    t = np.linspace(0.0, 2 * np.pi, 12, endpoint=False) + 0.1
    rim = forward(np.c_[-6e-3 + 3e-3 * np.cos(t), 3e-3 * np.sin(t)])
    centre = rim.mean(axis=0)
    x = np.vstack([forward(inner), centre + 0.95 * (rim - centre), centre + 0.8 * (rim - centre)])
    with pytest.raises(ValueError, match="not mapped back"):
        maskcheck.invert(forward, x, cfg.stretches)
    membrane = membrane_polygon(cfg.membrane)
    told = Told()
    logging.getLogger(maskcheck.__name__).addHandler(told)
    told_m = maskcheck.TOLD_BEYOND_CELLS * element_size(cfg)  # to_reference's: 0.05 mm
    back = maskcheck.invert(forward, x, cfg.stretches, membrane, told_m)
    np.testing.assert_allclose(back[:40], inner, rtol=0, atol=1e-10)
    onto, wanted = back[40:], x[40:]
    radius = np.hypot(onto[:, 0] + 6e-3, onto[:, 1])
    assert np.all(radius <= 3e-3 + 1e-12) and np.all(radius >= 3e-3 * (1 - 1e-4))
    hole = shapely.get_parts(membrane.boundary)[1]
    dense = shapely.get_coordinates(
        shapely.line_interpolate_point(hole, np.linspace(0.0, hole.length, 20000))
    )
    images = forward(dense)
    nearest = np.hypot(*(images[None, :, :] - wanted[:, None, :]).transpose(2, 0, 1)).min(axis=1)
    mine = np.hypot(*(forward(onto) - wanted).T)
    assert np.all(mine <= nearest + 1e-9) and np.all(mine > 1e-4)
    # told, as from another mesh, where the package logs (rank 0 once a command configured
    # it: the other ranks log nothing)
    logged = logging.getLogger(maskcheck.__name__).isEnabledFor(logging.WARNING)
    assert not logged or "24 of the mask's points lie beyond the membrane" in told.text
    # a few micrometres beyond (a curved edge's image drawn as chords): put on it untold
    told.messages.clear()
    near = centre + (1 - 2e-6 / np.hypot(*(rim - centre).T))[:, None] * (rim - centre)
    back = maskcheck.invert(forward, near, cfg.stretches, membrane, told_m)
    logging.getLogger(maskcheck.__name__).removeHandler(told)
    radius = np.hypot(back[:, 0] + 6e-3, back[:, 1])
    assert np.all(radius >= 3e-3 * (1 - 1e-4)) and "beyond" not in told.text


def test_a_point_on_a_holes_image_that_newton_ends_in_the_hole_is_mapped_back():
    """A mask's contour along a free hole: Newton's iterates for a point on the hole's
    image entered the hole, where the prestretch map extrapolates the nearest cell's
    displacement, and cycled or stopped there (a lab's two-electrode mask at mesh 16:
    residual 7.05 mm, every sharp check and solve --mask refused). The edge point whose
    image it is (3e-13 m away) is its reference point. Here the map extrapolates the
    hole's 1 mm outward displacement into it (x 1.5 stretched), and Newton from the frame's
    1.6 ends 1 mm from the centre."""
    hole = shapely.Point(0.0, 0.0).buffer(3e-3, quad_segs=64)
    membrane = shapely.box(-0.01, -0.01, 0.01, 0.01).difference(hole)

    def forward(X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=float).reshape(-1, 2)
        r = np.hypot(X[:, 0], X[:, 1])
        out = 1.5 * X
        within = r < 2.99e-3  # inside the hole, clear of its polygon's chords
        out[within] += 3e-3 * X[within] / r[within, None]
        return out

    edge = np.asarray(hole.exterior.coords)[5]
    x = forward(edge)
    back = maskcheck.invert(forward, x, (1.6, 1.6), membrane)
    np.testing.assert_allclose(back[0], edge, rtol=0, atol=1e-10)


def test_solve_mask_of_a_run_gives_its_sharp_value(tmp_path):
    """A short optimize of the pure-shear strip scores its mask; ``solve --mask`` of that
    file solves its own prestretch to map it back: the run's value to solver round-off."""
    from dea_fenicsx.app.cli import main

    small = tmp_path / "small.toml"
    text = (Path(config.__file__).parent.parent / "cases" / "pure-shear.toml").read_text()
    # the round trip of the mask, not the fabrication limits (on by default: the clean-up of
    # a 2-iteration design on this coarse grid moves the mask 0.4 % from the contour)
    nothing_held = "[design]\nmin_feature_mm = 0.0\nmin_area_mm2 = 0.0\nwiring = false\n"
    text = text.replace("n = 120", "n = 40").replace("grid = 241", "grid = 81")
    small.write_text(text.replace("[design]\n", nothing_held))
    out = tmp_path / "run"
    args = ["optimize", str(small), "--max-iter", "2", "--no-report", "-q", "--out", str(out)]
    assert main(args) == 0
    r = json.loads((out / "result.json").read_text())
    assert r["conforming"]["mask"] == "mask.dxf" and "mask_check" in r
    assert r["objective_sharp_mm"] == r["conforming"]["objective_mm"]
    assert r["objective_sharp_mm"] == pytest.approx(r["objective_levelset_sharp_mm"], rel=REL)
    record = tmp_path / "mask.json"
    assert main(["solve", str(small), "--mask", str(out / "mask.dxf"), "--json", str(record)]) == 0
    rec = json.loads(record.read_text())
    assert rec["objective_sharp_mm"] == pytest.approx(r["objective_sharp_mm"], rel=1e-9)
    assert r["mask_check"].pop("repaired_mm2") is None  # nothing held: drawn as it is
    assert rec["mask_check"] == r["mask_check"]


def test_solve_mask_of_several_electrodes_gives_the_runs_sharp_value(tmp_path):
    """The plate case's run scores its two electrodes' mask in every load case; ``solve
    --mask`` of it gives each load case's value; ``--voltage`` with it exits 2."""
    from dea_fenicsx.app.cli import main

    small = tmp_path / "plate.toml"
    text = (Path(config.__file__).parent.parent / "cases" / "plate.toml").read_text()
    small.write_text(text + "\n[mesh]\nn = 12\n\n[levelset]\ngrid = 41\nsmoothing_mm = 1.5\n")
    out = tmp_path / "run"
    args = ["optimize", str(small), "--max-iter", "2", "--no-report", "-q", "--out", str(out)]
    assert main(args) == 0
    r = json.loads((out / "result.json").read_text())
    assert r["conforming"]["mask"] == "mask.dxf" and set(r["mask_check"]) == {"A", "B"}
    assert r["intuitive"]["conforming"]["mask"] == "mask_intuitive.dxf"
    assert r["objective_sharp_mm"] == pytest.approx(r["objective_levelset_sharp_mm"], rel=REL)
    record = tmp_path / "mask.json"
    dxf = str(out / "mask.dxf")
    assert main(["solve", str(small), "--mask", dxf, "--json", str(record)]) == 0
    rec = json.loads(record.read_text())
    assert rec["objective_sharp_mm"] == pytest.approx(r["objective_sharp_mm"], rel=1e-9)
    for a, b in zip(rec["load_cases"], r["conforming"]["load_cases"], strict=True):
        assert a["objective_mm"] == pytest.approx(b["objective_mm"], rel=1e-9)
    for check in r["mask_check"].values():  # only the run knows its drawing's repair
        check.pop("repaired_mm2")
    assert rec["mask_check"] == r["mask_check"]
    assert main(["solve", str(small), "--mask", dxf, "--voltage", "5"]) == 2
