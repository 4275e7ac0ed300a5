"""Fabrication masks: closed polylines in mm, DXF read back with ezdxf, minimum feature size."""

import dataclasses
import xml.etree.ElementTree as ET

import ezdxf
import numpy as np
import pytest

from dea_fenicsx import config, levelset
from dea_fenicsx.app import mask, maskfile

# the drawing as it is: no fabrication limits (the designs carry parts under them on
# purpose); the repair of a drawing under them is tests/test_mask_repair.py's
CFG = config.load("case1", overrides={"design.min_feature_mm": 0, "design.min_area_mm2": 0})


def _design(grid):
    """Electrode on most of the membrane, with a big and a small hole, a small island inside
    the big hole and a thin sliver sticking out of the electrode into the big hole."""
    X, Y = grid.X, grid.Y
    body = levelset.intersection(0.015 - np.abs(X), 0.015 - np.abs(Y))  # 30 x 30 mm square
    big_hole = np.hypot(X - 0.005, Y) - 0.006  # positive outside the hole
    small_hole = np.hypot(X + 0.009, Y + 0.009) - 0.0004
    island = 0.0004 - np.hypot(X - 0.007, Y - 0.002)
    sliver = levelset.intersection(0.0002 - np.abs(Y + 0.003), 0.004 - np.abs(X - 0.002))
    phi = levelset.intersection(body, big_hole, small_hole)
    return levelset.union(phi, island, sliver)


@pytest.fixture(scope="module")
def grid():
    return levelset.Grid.square(0.02, 161)


def test_dxf_area_matches_design_area_times_prestretch_squared(grid, tmp_path):
    phi = _design(grid)
    area_ref_mm2 = levelset.exact_area(phi, grid) * 1e6
    for configuration, ratio in (("prestretched", CFG.prestretch**2), ("reference", 1.0)):
        # the cleaned polylines (no grid-scale zig-zag) keep the area to 1e-4
        m = mask.electrode_mask(grid, phi, CFG, configuration)
        assert m.area_mm2 == pytest.approx(area_ref_mm2 * ratio, rel=1e-4)
        # exact without the cleaning: the same marching-squares polygons as exact_area
        raw = mask.electrode_mask(grid, phi, CFG, configuration, clean=False)
        assert raw.area_mm2 == pytest.approx(area_ref_mm2 * ratio, rel=1e-9)
        path = mask.write_dxf(m, tmp_path / f"{configuration}.dxf")
        area = maskfile.read_dxf_area(path)
        assert area == pytest.approx(m.area_mm2, rel=1e-9)
        doc = ezdxf.readfile(path)
        assert doc.units == ezdxf.units.MM
        polylines = list(doc.modelspace().query("LWPOLYLINE"))
        assert all(p.closed for p in polylines)
        layers = [p.dxf.layer for p in polylines]
        # the body with the sliver, the island; the two holes as separate contours; the frame
        assert layers.count("ELECTRODE") == 2 and layers.count("HOLES") == 2
        assert layers.count("FRAME") == 1
        frame = next(p for p in polylines if p.dxf.layer == "FRAME")
        xy = np.array([(q[0], q[1]) for q in frame.get_points("xy")])
        assert np.abs(xy).max() == pytest.approx(20.0 * np.sqrt(ratio))


def test_holes_are_clockwise_outers_counter_clockwise(grid):
    m = mask.electrode_mask(grid, _design(grid), CFG)
    assert all(mask.ring_area(r) > 0 for r in m.outers)
    assert all(mask.ring_area(r) < 0 for r in m.holes)
    assert all(np.array_equal(r[0], r[-1]) for r in m.rings)


def test_min_feature_removes_slivers_islands_and_small_holes(grid, tmp_path):
    phi = _design(grid)
    m0 = mask.electrode_mask(grid, phi, CFG, "reference")
    m1 = mask.electrode_mask(grid, phi, CFG, "reference", min_feature_mm=1.0)
    assert (len(m0.outers), len(m0.holes)) == (2, 2)
    # island (0.8 mm) and small hole (0.8 mm) gone, sliver (0.4 mm wide) shaved off
    assert (len(m1.outers), len(m1.holes)) == (1, 1)
    body = 30.0**2 - np.pi * 6.0**2
    assert m1.area_mm2 == pytest.approx(body, rel=2e-3)
    # the sliver's 6.2 mm x 0.4 mm peninsula into the big hole is gone (island and small
    # hole have the same area and cancel)
    peninsula = 0.4 * (6.0 - (5.0 - np.sqrt(6.0**2 - 3.0**2)))
    assert m0.area_mm2 - m1.area_mm2 == pytest.approx(peninsula, abs=0.3)
    # the boundary of features larger than the minimum stays where it was (only the convex
    # corners of the square are rounded, by at most (4 - pi) r^2 each)
    outer1 = max(m1.outers, key=lambda r: abs(mask.ring_area(r)))
    corners = 4 * (4 - np.pi) * 0.5**2
    assert 30.0**2 - corners <= abs(mask.ring_area(outer1)) <= 30.0**2 + 1e-9
    # in the prestretched configuration the size is measured there: 3 mm there = 1 mm here
    m3 = mask.electrode_mask(grid, phi, CFG, "prestretched", min_feature_mm=3.0)
    assert (len(m3.outers), len(m3.holes)) == (1, 1)
    assert m3.area_mm2 == pytest.approx(m1.area_mm2 * 9, rel=1e-9)
    # without small features the mask does not change
    smooth = levelset.intersection(0.015 - np.abs(grid.X), 0.015 - np.abs(grid.Y))
    a = mask.electrode_mask(grid, smooth, CFG, min_feature_mm=2.0).area_mm2
    assert a == pytest.approx(mask.electrode_mask(grid, smooth, CFG).area_mm2, rel=1e-12)


def test_svg_is_millimetres_and_even_odd(grid, tmp_path):
    m = mask.electrode_mask(grid, _design(grid), CFG)
    path = mask.write_svg(m, tmp_path / "mask.svg")
    root = ET.parse(path).getroot()
    width = root.get("width")
    assert width.endswith("mm") and float(width[:-2]) == pytest.approx(2 * 60 * 1.05)
    ns = {"s": "http://www.w3.org/2000/svg"}
    electrode = root.find("s:path[@id='electrode']", ns)
    assert electrode.get("fill-rule") == "evenodd"
    assert electrode.get("d").count("M ") == len(m.rings) == 4


@pytest.mark.mpi
def test_prestretch_map_is_the_solved_prestretch():
    """x = X + u_pre(X) from the solved state equals lambda_p X (homogeneous frame), which
    the map of a framed membrane is, exactly and without a solve."""
    from dolfinx import fem

    from dea_fenicsx.app.post import point_values
    from dea_fenicsx.optim.analysis import Problem

    cfg = config.replace(CFG, mesh_n=8)
    problem = Problem.build(cfg)
    mapping = mask.prestretch_map(problem.state)
    assert problem.state.w_pre is None
    rng = np.random.default_rng(0)
    X = rng.uniform(-0.02, 0.02, size=(50, 2))
    X[:4] = [[-0.02, -0.02], [0.02, 0.0], [0.0, 0.02], [0.013, -0.02]]  # on the frame too
    np.testing.assert_array_equal(mapping(X), cfg.prestretch * X)
    state = problem.state
    state.solve_prestretch()
    u_pre = fem.Function(state.V)
    u_pre.x.array[:] = state.w_pre[state.V_to_W]
    inside = X[4:]
    solved = inside + point_values(u_pre, inside)[:, :2]
    np.testing.assert_allclose(solved, cfg.prestretch * inside, rtol=0, atol=1e-12)


def test_bad_options():
    grid = levelset.Grid.square(0.02, 21)
    with pytest.raises(ValueError, match="configuration"):
        mask.electrode_mask(grid, -grid.X, CFG, "deformed")
    with pytest.raises(ValueError, match="minimum feature"):
        mask.electrode_mask(grid, -grid.X, CFG, min_feature_mm=-1)


def test_the_mask_carries_the_membranes_outline_and_holes():
    """A circular membrane with a hole: the mask's membrane is that disk minus the hole in
    the mask's configuration, and the pattern's fraction is relative to it."""
    from dea_fenicsx import config, geometry
    from dea_fenicsx.app import mask as mask_mod
    from dea_fenicsx.optim.analysis import design_grid

    cfg = config.load("circle")
    hole = geometry.hole_ring({"center": (-0.01, 0.0), "radius": 3e-3})
    cfg = dataclasses.replace(cfg, membrane=dataclasses.replace(cfg.membrane, holes=(hole,)))
    grid = design_grid(cfg)
    phi = -grid.X  # the left half
    for configuration, scale in (("reference", 1.0), ("prestretched", cfg.prestretch)):
        m = mask_mod.electrode_mask(grid, phi, cfg, configuration)
        outline, inner = m.membrane_mm
        assert mask_mod.ring_area(outline) > 0 > mask_mod.ring_area(inner)
        disk = np.pi * (20.0 * scale) ** 2 - np.pi * (3.0 * scale) ** 2
        assert m.membrane_area_mm2 == pytest.approx(disk, rel=2e-4)  # 256-gons
        assert np.max(np.hypot(*outline.T)) == pytest.approx(20.0 * scale, rel=1e-9)


@pytest.mark.mpi
def test_the_prestretched_mask_of_free_edges_is_the_solved_state():
    """The pure-shear strip (free left and right edges): in the prestretched mask the
    membrane's free edge curves inwards as the solved prestretch has it (not the frame's
    diag(lambda_x, lambda_y) X of its corners), and the target sits where that state puts
    it."""
    from mpi4py import MPI

    from dea_fenicsx import config
    from dea_fenicsx.app import mask as mask_mod
    from dea_fenicsx.optim.analysis import Problem

    small = {"mesh.n": 48, "levelset.grid": 121, "levelset.smoothing_mm": 1.0}
    cfg = config.load("pure-shear", overrides=small)
    problem = Problem.build(cfg, MPI.COMM_WORLD)
    grid = problem.grid
    pre_map = mask_mod.prestretch_map(problem.state)
    m = mask_mod.electrode_mask(grid, -grid.X, cfg, "prestretched", mapping=pre_map)
    outline = m.membrane_mm[0]
    mid = outline[np.abs(outline[:, 1]) < 1.0]
    right = float(mid[:, 0].max())
    half = cfg.membrane.bounds[2]
    solved = pre_map(np.array([[half, 0.0], [half - 1e-4, 0.0]])) * 1e3
    assert right == pytest.approx(solved[0, 0], abs=1e-6)
    # the frame's map would leave it at lambda_x W / 2
    assert right < half * 1e3 - 1.0
    np.testing.assert_allclose(m.targets_mm[0], solved[1], atol=1e-9)
    # the corners are clamped: where the frame puts them (lambda_y = 3 times 10 mm)
    corner = outline[np.argmin(np.hypot(outline[:, 0] - half * 1e3, outline[:, 1] - 30.0))]
    np.testing.assert_allclose(corner, [half * 1e3, 30.0], atol=1e-6)


@pytest.mark.mpi
def test_the_solved_prestretch_puts_the_clamped_edges_where_the_clamp_does(tmp_path):
    """The plate's electrode A failed its mask check by a 1.2e-4 mm neck: its contact
    vertex on the left clamped edge, 0.11 mm below the top-left corner, lay 7e-15 mm
    inside the frame (the solved prestretch evaluated there errs by round-off, 1.4e-17 m
    at 1 point in 3). The map places every point of a clamped part by the clamp's own
    ``diag(lambda_x, lambda_y) X`` now, exactly: on the plate (glued body, every edge
    clamped) and on the pure-shear strip (clamped top and bottom, free sides), whose mask
    drawn with it has its frame and the electrode's contacts on the clamp to the bit and
    passes its check; two ranks as one."""
    from mpi4py import MPI

    from dea_fenicsx.app import maskcheck
    from dea_fenicsx.optim.analysis import Problem

    comm = MPI.COMM_WORLD
    s = np.linspace(0.0, 1.0, 501)
    for case, n in (("plate", 16), ("pure-shear", 30)):
        cfg = config.load(case, overrides={"mesh.n": n, "levelset.grid": 121})
        problem = Problem.build(cfg, comm)
        pre_map = mask.prestretch_map(problem.state)
        x0, y0, x1, y1 = cfg.membrane.bounds
        top = np.c_[x0 + (x1 - x0) * s, y1 + 0 * s]
        bottom = np.c_[x0 + (x1 - x0) * s, y0 + 0 * s]
        X = np.vstack([top, bottom] + ([np.c_[x0 + 0 * s, y0 + (y1 - y0) * s]] if n == 16 else []))
        assert np.array_equal(pre_map(X), X * np.asarray(cfg.stretches)), case
    # the strip's electrode meeting the top clamp at 37 degrees, off the free edge
    grid, a = problem.grid, np.radians(37.0)
    phi = levelset.half_plane(grid, (0.03, 0.01), (-np.sin(a), np.cos(a)))
    phi = np.minimum(np.minimum(phi, grid.Y + 0.005), 0.055 - grid.X)
    m = mask.electrode_mask(grid, phi, cfg, "prestretched", mapping=pre_map)
    verts, frame = np.vstack(m.outers), m.membrane_mm[0]
    for pts in (verts, frame):
        on = np.abs(np.abs(pts[:, 1]) - 30.0) < 1e-6
        assert on.sum() >= 2 and np.all(np.abs(pts[on, 1]) == 30.0)
    path = mask.write_dxf(m, tmp_path / f"rank{comm.rank}.dxf")
    out = maskcheck.check(
        maskcheck.read(path, cfg), maskcheck.terminals(cfg, "prestretched"), 1.0, 10.0
    )
    assert out["gap_mm"]["value"] is None and out["unwired_islands"]["count"] == 0
    assert out["pass"], out


def test_vertices_on_the_frame_lie_on_it_exactly(tmp_path):
    """The electrode's vertices on the frame are snapped onto it: a prestretch map that
    lands them 1e-14 mm inside (the solved map's round-off) left a sliver of gap along the
    frame, and a contour meeting the frame at 37 degrees read back as a wedge, a neck at
    every radius (Case I's 1 mm mask: 2e-4 mm)."""
    from dea_fenicsx.app import maskcheck

    grid = levelset.Grid.square(CFG.half, 81)
    angle = np.radians(37.0)
    # the top-left corner cut off by a line through (-8, 20) mm at 37 degrees to the frame
    phi = levelset.half_plane(grid, (-0.008, 0.02), (np.sin(angle), -np.cos(angle)))
    inward = lambda X: 3.0 * X - 1e-17 * np.sign(X)  # noqa: E731  (1e-14 mm inside)
    m = mask.electrode_mask(grid, phi, CFG, "prestretched", mapping=inward)
    verts = np.vstack(m.outers)
    near = np.abs(np.abs(verts) - 60.0) < 1e-6
    assert near.sum() >= 4 and np.all(np.abs(verts[near]) == 60.0)
    back = maskcheck.read(mask.write_dxf(m, tmp_path / "m.dxf"), CFG)
    out = maskcheck.check(back, maskcheck.terminals(CFG, "prestretched"), 1.0, 10.0)
    assert out["feature_width_mm"] == {"value": None, "pass": True}
    assert out["pass"], out
