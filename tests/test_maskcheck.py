"""The mask check (``app.maskcheck``) on hand-made polygons (mm): widths by opening and
closing, islands, holes, wiring; and a mask DXF read back."""

import numpy as np
import pytest
import shapely

from dea_fenicsx import config
from dea_fenicsx.app import mask, maskcheck

FRAME = shapely.box(-20, -20, 20, 20)
EDGE = FRAME.exterior


def _mask(*polys) -> maskcheck.MaskPolygons:
    return maskcheck.MaskPolygons(shapely.MultiPolygon(list(polys)), FRAME, "reference")


def _strip(width: float) -> shapely.Polygon:
    """A strip from the left edge of the frame to x = 10 mm, ``width`` wide."""
    return shapely.box(-20, -0.5 * width, 10, 0.5 * width)


@pytest.mark.parametrize(("width", "passes"), [(0.6, False), (2.0, True)])
def test_a_strip_passes_a_1mm_check_when_wider(width, passes):
    out = maskcheck.check(_mask(_strip(width)), EDGE, 1.0, 0.0)
    assert out["feature_width_mm"]["pass"] is passes
    # the measured width is the strip's (its free end's 90-degree corners are rounding)
    assert out["feature_width_mm"]["value"] == pytest.approx(width, rel=0.02)
    assert out["unwired_islands"]["count"] == 0 and out["pass"] is passes
    # the strip's square end: the largest arc in its corners has half its width
    assert out["curvature_radius_mm"]["value"] == pytest.approx(0.5 * width)
    assert out["curvature_radius_mm"]["pass"] is passes


def test_an_island_off_the_frame_is_unwired_and_a_small_hole_fails():
    wired = shapely.box(-20, -20, -5, 20).difference(shapely.Point(-12, 0).buffer(0.5))
    island = shapely.Point(8, 8).buffer(3.0)
    out = maskcheck.check(_mask(wired, island), EDGE, 0.5, 1.0)
    assert out["islands"] == 2 and out["holes"] == 1
    assert out["unwired_islands"] == {
        "count": 1,
        "area_mm2": pytest.approx(np.pi * 9, rel=2e-3),
        "pass": False,
    }
    hole = out["smallest_hole_mm2"]
    assert hole["value"] == pytest.approx(np.pi * 0.25, rel=2e-3) and hole["pass"] is False
    assert out["smallest_island_mm2"]["pass"] is True
    # the 1 mm hole is a gap of 1 mm: it passes 0.5 mm, the electrode's widths too
    assert out["gap_mm"]["pass"] and out["feature_width_mm"]["pass"]
    assert out["gap_mm"]["value"] == pytest.approx(1.0, rel=0.02)
    # the smallest curvature radius off the frame: the 0.5 mm hole's (the box's corners on
    # the frame aside)
    assert out["curvature_radius_mm"]["value"] == pytest.approx(0.5, rel=0.01)
    assert out["pass"] is False


def test_a_narrow_gap_between_islands_fails():
    left, right = shapely.box(-20, -20, -0.4, 20), shapely.box(0.4, -20, 20, 20)
    out = maskcheck.check(_mask(left, right), EDGE, 1.0, 0.0)
    assert out["gap_mm"]["pass"] is False
    assert out["gap_mm"]["value"] == pytest.approx(0.8, rel=0.02)
    # the whole-width halves have no free corner: only the gap is narrow
    assert out["feature_width_mm"]["pass"] is True


def test_a_mask_dxf_reads_back_with_its_configuration(tmp_path):
    from dea_fenicsx import levelset

    cfg = config.load("case1")
    grid = levelset.Grid.square(cfg.half, 81)
    phi = levelset.half_plane(grid, (0.0, 0.0), (1.0, 0.0))  # the left half
    for configuration, scale in (("prestretched", cfg.prestretch), ("reference", 1.0)):
        m = mask.electrode_mask(grid, phi, cfg, configuration)
        path = mask.write_dxf(m, tmp_path / f"{configuration}.dxf")
        back = maskcheck.read(path, cfg)
        assert back.configuration == configuration
        assert back.electrode.area == pytest.approx(0.5 * (40 * scale) ** 2, rel=1e-9)
        out = maskcheck.check(back, maskcheck.terminals(cfg, configuration), 1.0, 1.0)
        assert out["unwired_islands"]["count"] == 0 and out["pass"]


@pytest.mark.parametrize("key", ["design.min_feature_mm", "design.min_area_mm2"])
def test_negative_limits_are_refused_naming_the_key(key):
    with pytest.raises(config.ConfigError, match=key.replace(".", r"\.")):
        config.load("case1", overrides={key: -1.0})
    other = "design.min_area_mm2" if "feature" in key else "design.min_feature_mm"
    cfg = config.load("case1", overrides={key: 2.0, other: 0.0})  # the other one off
    assert (cfg.min_feature, cfg.min_area) == ((2e-3, 0.0) if "feature" in key else (0.0, 2e-6))


def test_a_contact_vertex_1e9_mm_inside_the_frame_is_read_onto_it(tmp_path):
    """A hand-made DXF (Case I's prestretched 120 mm frame) whose electrode cuts the
    top-left corner off at 37 degrees to the top edge, its contact vertex there 1e-9 mm
    inside the frame: read back, the vertex lies on the frame (``TOUCH_MM``), so the
    sliver of gap along the frame is gone and no neck is read; a vertex 0.01 mm inside
    (beyond ``TOUCH_MM``) is left where it is drawn."""
    import ezdxf

    cfg = config.load("case1")
    a = 60.0
    run = 40.0 * np.tan(np.radians(37.0))  # the cut from (-20, 60) down the left edge
    for offset, on_frame in ((1e-9, True), (1e-2, False)):
        doc = ezdxf.new()
        msp = doc.modelspace()
        frame = [(-a, -a), (a, -a), (a, a), (-a, a)]
        msp.add_lwpolyline(frame, close=True, dxfattribs={"layer": "FRAME"})
        # along the top edge to the frame's corner, down the left edge, back to (-20, 60)
        electrode = [(-20.0, a - offset), (-a, a), (-a, a - run)]
        msp.add_lwpolyline(electrode, close=True, dxfattribs={"layer": "ELECTRODE"})
        path = tmp_path / f"hand{offset:g}.dxf"
        doc.saveas(path)
        back = maskcheck.read(path, cfg)
        assert back.configuration == "prestretched"
        ys = shapely.get_coordinates(back.electrode)[:, 1]
        assert (np.count_nonzero(ys == a) >= 2) is on_frame
        if on_frame:
            out = maskcheck.check(back, maskcheck.terminals(cfg, "prestretched"), 1.0, 10.0)
            assert out["feature_width_mm"]["pass"] and out["gap_mm"]["value"] is None
            assert out["unwired_islands"]["count"] == 0 and out["pass"], out


def test_the_reach_test_samples_a_long_piece_coarsely_first_with_the_same_answer():
    """``polylines._reaching`` on ``SAMPLE`` points first: a 60 mm sliver 5 mm from what
    the opening keeps reaches (settled by the coarse points, which at ``r / 8`` would be
    9.6 million), a corner's tip next to it does not, as on every ``r / 8`` point; a piece
    long enough for the coarse pass whose far end alone reaches is found there."""
    from dea_fenicsx.app import polylines

    r = 1e-4
    kept = shapely.box(0.0, 0.0, 10.0, 10.0)
    sliver = shapely.box(-60.0, 15.0, 0.0, 15.001)
    tip = shapely.Polygon([(10.0, 10.0), (10.0 + 0.5 * r, 10.0), (10.0, 10.0 + 0.5 * r)])
    far = shapely.box(10.0, 0.0, 10.0 + 3 * r, 50.0)
    fine = shapely.points(shapely.get_coordinates(shapely.segmentize(tip.boundary, r / 8)))
    expected = float(np.max(shapely.distance(fine, kept))) > polylines.REACH * r
    got = polylines._reaching(shapely.boundary([sliver, tip, far]), kept, r)
    assert got.tolist() == [True, expected, True] and expected is False


def test_the_reach_test_of_many_pieces_is_each_pieces_distances():
    """``polylines._reaching`` of many pieces at once (prepared ``dwithin``, the points of
    every piece in one call) against the definition piece by piece: the largest plain
    ``shapely.distance`` from the piece's points ``r / 8`` apart to what the opening keeps
    (a star of 1 000 vertices), beyond ``REACH r``."""
    from dea_fenicsx.app import polylines

    r = 0.5
    t = np.linspace(0.0, 2 * np.pi, 1000, endpoint=False)
    radius = 10.0 + 2.0 * np.sin(7 * t)
    kept = shapely.Polygon(np.column_stack([radius * np.cos(t), radius * np.sin(t)]))
    rng = np.random.default_rng(7)
    centres = rng.uniform(-14.0, 14.0, (60, 2))
    sizes = rng.uniform(0.05, 1.5, (60, 2))
    pieces = shapely.box(*(centres - sizes).T, *(centres + sizes).T).tolist()
    pieces.append(shapely.box(-13.0, -0.02, 13.0, 0.02))  # across it, both ends out
    boundaries = shapely.boundary(pieces)
    got = polylines._reaching(boundaries, kept, r)
    plain = []
    for b in boundaries:
        points = shapely.points(shapely.get_coordinates(shapely.segmentize(b, r / 8)))
        plain.append(float(np.max(shapely.distance(points, kept))) > polylines.REACH * r)
    assert got.tolist() == plain
    assert 10 < sum(plain) < len(plain)  # both answers among them


def test_the_printed_verdict_is_the_records_and_the_curvature_a_note():
    """A mask that passes with a corner sharper than half the feature reads 'passed' (it
    read 'failed: curvature_radius_mm' beside "pass": true), the corner noted; a failed
    limit still reads failed."""
    from dea_fenicsx.app.sharpsolve import describe

    entry = {"value": 2.0, "pass": True}
    check = {
        "configuration": "prestretched",
        "min_feature_mm": 1.0,
        "min_area_mm2": 10.0,
        "feature_width_mm": dict(entry),
        "curvature_radius_mm": {"value": 0.0107, "pass": False},
        "islands": 1,
        "holes": 0,
        "unwired_islands": {"count": 0, "area_mm2": 0.0, "pass": True},
        "pass": True,
    }
    record = {
        "case": "c",
        "design": "intuitive",
        "voltage_kV": 6.0,
        "objective_sharp_mm": 1.0,
        "conforming": {"cells": 10},
        "mask_check": check,
    }
    line = describe(record)[-1]
    assert "passed; 1 island (0 unwired), 0 holes" in line and "failed" not in line
    assert "sharpest corner curves at 0.0107 mm" in line
    check["feature_width_mm"]["pass"] = False
    assert "failed: feature_width_mm; 1 island" in describe(record)[-1]
    check.update(islands=3, holes=1)
    assert "; 3 islands (0 unwired), 1 hole" in describe(record)[-1]


def test_a_vertex_snapped_near_a_corner_of_the_edge_is_no_feature():
    """A lab's mask (a hole of a CAD outline, prestretched): the electrode's vertex on the
    hole's edge 2.2e-4 mm from the edge polygon's vertex left a wedge the opening cut off
    at every radius up to 1e-3 mm, so the width read 1.3e-4 mm beside a check that passed
    at 1 mm. The drawing's own tolerance (``TOUCH_MM``) is held beside ``REACH r``: no
    narrow piece, no width, at any radius (the piece, clipped from the mask, as it was)."""
    from dea_fenicsx.app import polylines

    electrode = shapely.from_wkt(
        "POLYGON ((-21.109593481043646 11.481682527509907, -21.23763789684684 "
        "11.664711991265293, -21.2918738539911 11.782204091900578, -21.041353461050672 "
        "11.782204091900578, -21.109593481043646 11.481682527509907))"
    )
    membrane = shapely.from_wkt(
        "POLYGON ((-21.031492370808497 11.825631251895423, -21.109643323777775 "
        "11.481463025574888, -21.186654537517114 11.132642815711977, -21.240409352871506 "
        "10.882204091900578, -21.709695786140852 10.882204091900578, -21.709695786140852 "
        "12.082204091900577, -20.9715712837326 12.082204091900577, -21.031492370808497 "
        "11.825631251895423))"
    )
    corner = shapely.Point(-21.109593481043646, 11.481682527509907)
    assert shapely.distance(corner, membrane.boundary) < 1e-12  # on the edge
    for r in (1e-4, 5e-4, 1e-3, 0.5):
        assert polylines.narrow_pieces(electrode, membrane, r) == []
    assert maskcheck.smallest_width(shapely.MultiPolygon([electrode]), membrane) is None
