"""The repair of a drawn mask under the loop's limits (``polylines.repair``, issue 31): a
prestretched drawing with a 0.6 mm part fails the mask check and the independent check of
tests/test_mask_fabricable.py, and passes both repaired; a mask that passes comes back
bit for bit.

The hand-made drawing (Case I prestretched, frame half side 60 mm): a strip on the left
frame, a disk of radius 8 mm joined to it by a 0.6 mm neck 5.2 mm long, and a 0.6 mm spur
4 mm long out of the disk. The neck is widened by the radius (0.5 mm) on each side, not
cut (the disk would be unwired): ``2 x 0.5 x 5.2 = 5.2`` mm^2 added, and the fillets at its
ends (``2 (1 - pi / 4) r^2`` at the strip, less where it meets the disk); the spur is
removed, ``0.6 x 4 = 2.4`` mm^2 (less its end in the disk), and so are the strip's two free
corners off the frame, ``2 (1 - pi / 4) r^2 = 0.107`` mm^2. The polylines within ``2 r``
of the changes are then cleaned at the radius (the seams), which rounds those corners and
the fillets a little further: up to 0.2 mm^2 more removed, and no corner sharper than the
radius is left (``curvature_radius_mm``).
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from test_mask_fabricable import fabrication_faults

from dea_fenicsx import config, levelset
from dea_fenicsx.app import mask, maskcheck, polylines

CFG = config.load("case1")  # min_feature_mm = 1, min_area_mm2 = 10
FRAME = np.array([(-60.0, -60.0), (60.0, -60.0), (60.0, 60.0), (-60.0, 60.0), (-60.0, -60.0)])


def _hand_made(spur: bool) -> mask.Mask:
    """The drawing of the module docstring (the spur optional) as a prestretched mask."""
    parts = [
        shapely.box(-60, -10, -20, 10),
        shapely.box(-20.1, -0.3, -14.9, 0.3),  # the neck, 0.6 mm
        shapely.Point(-7.0, 0.0).buffer(8.0, quad_segs=32),
    ]
    if spur:
        parts.append(shapely.box(0.9, -0.3, 5.0, 0.3))  # out of the disk's edge at x = 1
    electrode = shapely.union_all(parts)
    return mask.Mask(
        configuration="prestretched",
        outers=[np.asarray(electrode.exterior.coords)],
        frame_half_mm=60.0,
        membrane_mm=[FRAME],
    )


def _check(m: mask.Mask, tmp_path) -> dict:
    path = mask.write_dxf(m, tmp_path / "m.dxf")
    return maskcheck.check(
        maskcheck.read(path, CFG), maskcheck.terminals(CFG, "prestretched"), 1.0, 10.0
    )


@pytest.mark.parametrize("spur", [False, True])
def test_a_drawn_part_of_0_6_mm_fails_and_passes_repaired(tmp_path, spur):
    drawn = _hand_made(spur)
    before = _check(drawn, tmp_path)
    assert not before["feature_width_mm"]["pass"]
    assert before["feature_width_mm"]["value"] == pytest.approx(0.6, abs=0.01)
    faults = fabrication_faults(tmp_path / "m.dxf", 1.0, 10.0)
    assert any("narrower than 1.0 mm" in f for f in faults), faults

    repaired = polylines.repair(drawn, 1.0, 10.0)
    after = _check(repaired, tmp_path)
    assert after["pass"], after
    assert after["curvature_radius_mm"]["pass"], after["curvature_radius_mm"]
    assert after["islands"] == 1 and after["unwired_islands"]["count"] == 0
    assert fabrication_faults(tmp_path / "m.dxf", 1.0, 10.0) == []
    # the area changed (module docstring)
    e0, e1 = (maskcheck.rings_polygon(m.rings) for m in (drawn, repaired))
    corners = 2 * (1 - np.pi / 4) * 0.5**2
    spur_mm2 = 0.6 * 4.0 if spur else 0.0
    # the neck's fillets at the strip are the size of its corners (at the disk, less)
    assert e1.difference(e0).area == pytest.approx(5.2 + corners, abs=0.1)
    removed = e0.difference(e1).area
    assert corners + spur_mm2 - 0.05 <= removed <= corners + spur_mm2 + 0.2
    # the repair's overlays are on a grid of 5e-10 mm (``polylines.SNAP``): a floating one
    # of the two counts its slivers along the outline too, 1e-8 mm^2
    assert repaired.repaired_mm2 == pytest.approx(e0.symmetric_difference(e1).area, rel=1e-8)


def test_a_passing_mask_is_drawn_bit_for_bit():
    """A disk of radius 10 mm (30 mm prestretched) and the frame's strip: the repair
    returns the very mask, and ``electrode_mask`` the cleaned drawing unchanged."""
    grid = levelset.Grid.square(CFG.half, 81)
    phi = levelset.union(0.01 - np.hypot(grid.X - 0.004, grid.Y), 0.003 - (grid.X + CFG.half))
    drawn = mask.electrode_mask(grid, phi, CFG, "prestretched", clean=False)
    cleaned = polylines.clean_mask(drawn, min(grid.dx, grid.dy) * 1e3 * min(CFG.stretches))
    assert polylines.repair(cleaned, 1.0, 10.0) is cleaned
    m = mask.electrode_mask(grid, phi, CFG, "prestretched")
    assert m.repaired_mm2 is None
    assert len(m.rings) == len(cleaned.rings)
    assert all(np.array_equal(a, b) for a, b in zip(m.rings, cleaned.rings, strict=True))


def test_a_repair_that_changes_nothing_keeps_the_drawing():
    """A crack of 5 um between the two halves of the membrane is a gap the check finds at
    any radius, and one the repair leaves (thinner than ``THIN r``, the polygonal disks'
    error): the very mask comes back, as a passing one does, so that a piece at the
    check's limit, found on one rank and not on two by round-off, draws the same mask."""
    left = shapely.box(-60, -60, -20.0025, 60)
    right = shapely.box(-19.9975, -60, 60, 60)
    drawn = mask.Mask(
        configuration="prestretched",
        outers=[np.asarray(p.exterior.coords) for p in (left, right)],
        frame_half_mm=60.0,
        membrane_mm=[FRAME],
    )
    gaps = shapely.Polygon(FRAME).difference(left.union(right))
    assert polylines.narrow_pieces(gaps, shapely.Polygon(FRAME), 0.5)
    assert polylines.repair(drawn, 1.0, 10.0) is drawn


def test_a_sharp_bend_is_rounded_to_the_radius(tmp_path):
    """A strip 1.2 mm wide from the left frame that bends around an inner radius of 0.25
    mm (its arc drawn every 0.025 mm, as a wiring strip's path on the grid turns 30
    degrees in 0.2 mm) up to the top frame: it passes the check, but its polylines curve
    at 0.25 mm, under half the minimum feature. ``repair`` rounds the bend (``round_corners``) to
    0.5 mm and more, within a square millimetre, and the mask still passes."""
    c = (-50.0, 12.45)
    annulus = (
        shapely.Point(c)
        .buffer(1.45, quad_segs=64)
        .difference(shapely.Point(c).buffer(0.25, quad_segs=16))
    )
    quarter = annulus.intersection(shapely.box(-50.0, 0.0, -40.0, 12.45))
    electrode = shapely.union_all(
        [
            shapely.box(-60.0, 11.0, -50.0, 12.2),
            quarter,
            shapely.box(-49.75, 12.45, -48.55, 60.0),
        ]
    ).simplify(1e-9)
    drawn = mask.Mask(
        configuration="prestretched",
        outers=[np.asarray(electrode.exterior.coords)],
        frame_half_mm=60.0,
        membrane_mm=[FRAME],
    )
    before = _check(drawn, tmp_path)
    assert before["pass"], before
    assert before["curvature_radius_mm"]["value"] == pytest.approx(0.25, rel=0.01)
    rounded = polylines.repair(drawn, 1.0, 10.0)
    after = _check(rounded, tmp_path)
    assert after["pass"], after
    assert after["curvature_radius_mm"]["value"] >= 0.5
    e0, e1 = (maskcheck.rings_polygon(m.rings) for m in (drawn, rounded))
    assert 0.0 < rounded.repaired_mm2 == pytest.approx(e0.symmetric_difference(e1).area)
    assert rounded.repaired_mm2 < 1.0
    assert polylines.round_corners(rounded, 0.5) is rounded  # nothing sharp is left


def test_a_sliver_of_round_off_vertices_is_dropped_not_refused():
    """The repair merges the seams' vertices a round-off apart (``THIN r``); a speck whose
    vertices all lie that close (the pure-shear demo on two ranks) is dropped, where
    GEOS's ``remove_repeated_points`` refuses the whole geometry."""
    square = shapely.box(0.0, 0.0, 10.0, 10.0)
    sliver = shapely.Polygon([(20.0, 0.0), (20.005, 0.0), (20.006, 0.002)])
    both = shapely.MultiPolygon([square, sliver])
    with pytest.raises(shapely.errors.GEOSException):
        shapely.remove_repeated_points(both, 0.01)
    out = polylines._without_repeats(both, 0.01)
    assert out.equals(square)
