"""The membrane description (``dea_fenicsx.geometry``) and its ``[membrane]`` keys: shapes,
holes, named boundary parts, selectors, prestretch, queries; bad geometry named (exit 2)."""

import math

import numpy as np
import pytest
import shapely

from dea_fenicsx import config, geometry
from dea_fenicsx.app.cli import main

TARGET = [{"point_mm": [1.0, 2.0], "direction": [1.0, 0.0]}]


def _raw(**membrane) -> dict:
    return {"name": "t", "membrane": membrane, "targets": TARGET}


def test_the_square_of_today_is_the_default_description():
    cfg = config.load("case1")
    m = cfg.membrane
    assert m == geometry.square(cfg.side, prestretch=cfg.prestretch)
    assert m.shape == "square" and m.clamped == ("bottom", "right", "top", "left")
    assert m.bounds == (-0.02, -0.02, 0.02, 0.02) and m.area == pytest.approx(1.6e-3, rel=1e-15)
    # a changed side or prestretch moves the description with it
    m2 = config.replace(cfg, side=0.05, prestretch=2.0).membrane
    assert m2.bounds == (-0.025, -0.025, 0.025, 0.025) and m2.prestretch == (2.0, 2.0)
    # side_mm keeps its meaning
    assert config.from_dict(_raw(side_mm=30.0)).membrane.bounds[2] == pytest.approx(0.015)


def test_rectangle_sides_and_selectors():
    m = geometry.rectangle(0.06, 0.02, clamped=["top", "bottom"], prestretch=[4.0, 1.5])
    assert [p.name for p in m.parts] == ["bottom", "right", "top", "left"]
    assert m.clamped == ("bottom", "top") and m.prestretch == (4.0, 1.5)
    assert m.area == pytest.approx(1.2e-3, rel=1e-14)
    np.testing.assert_allclose(m.segment(m.parts[2]), [[0.03, 0.01], [-0.03, 0.01]])
    np.testing.assert_allclose(m.frame_map([[0.03, 0.01]]), [[0.12, 0.015]])
    # a box picks the parts lying in it: the right side only
    boxed = geometry.rectangle(0.06, 0.02, clamped=[{"box": (0.025, -0.02, 0.04, 0.02)}])
    assert boxed.clamped == ("right",)
    d = m.distance_to_boundary([[0.0, 0.0], [0.029, 0.0], [0.0, -0.0095]])
    np.testing.assert_allclose(d, [0.01, 0.001, 0.0005], atol=1e-15)


def test_circle_with_holes_queries_are_exact():
    holes = [
        geometry.hole_ring({"center": (0.008, 0.0), "radius": 0.003}),
        geometry.hole_ring({"points": [(-0.01, -0.002), (-0.006, -0.002), (-0.008, 0.004)]}),
    ]
    m = geometry.circle(0.02, holes=holes)
    assert [p.name for p in m.parts] == ["outer", "hole0", "hole1"]
    assert m.clamped == ("outer",)  # default: the outline clamped, holes free
    expected = math.pi * (0.02**2 - 0.003**2) - 0.5 * 0.004 * 0.006
    assert m.area == pytest.approx(expected, rel=1e-14)
    pts = [[0.0, 0.0], [0.008, 0.001], [-0.008, 0.0], [0.0199, 0.0], [0.02, 0.001]]
    assert m.contains(pts).tolist() == [True, False, False, True, False]
    np.testing.assert_allclose(m.distance_to_boundary([[0.0, 0.0], [0.0, 0.019]]), [0.005, 0.001])
    assert m.bounds == (-0.02, -0.02, 0.02, 0.02)


def test_polygon_edges_by_index():
    pts = [(0.0, 0.0), (0.03, 0.0), (0.03, 0.01), (0.0, 0.02)]
    m = geometry.polygon(pts, clamped=[0, "edge2"])
    assert [p.name for p in m.parts] == ["edge0", "edge1", "edge2", "edge3"]
    assert m.clamped == ("edge0", "edge2")
    assert m.area == pytest.approx(0.03 * 0.015, rel=1e-14)
    # a closed list (first point repeated) is the same polygon
    assert geometry.polygon([*pts, pts[0]], clamped=[1]).outline == m.outline


def test_config_builds_every_shape():
    rect = config.membrane.parse(
        {**_defaults(), "shape": "rectangle", "width_mm": 60.0, "height_mm": 20.0},
        {"width_mm": 60.0},
    )
    assert rect.bounds == pytest.approx((-0.03, -0.01, 0.03, 0.01))
    holes = [
        {"center_mm": [5.0, 0.0], "radius_mm": 2.0},
        {"outline_mm": [[-9, -1], [-6, -1], [-7, 2]]},
    ]
    circ = config.membrane.parse(
        {**_defaults(), "shape": "circle", "radius_mm": 15.0, "holes": holes, "prestretch": [3, 2]},
        {},
    )
    assert circ.outline.radius == pytest.approx(0.015) and len(circ.holes) == 2
    assert circ.prestretch == (3.0, 2.0) and circ.clamped == ("outer",)
    poly = [[0, 0], [30, 0], [30, 10], [0, 20]]
    m = config.membrane.parse(
        {**_defaults(), "shape": "polygon", "clamped": [0, {"box_mm": [29, -1, 31, 11]}]},
        {"outline_mm": poly},
    )
    assert m.clamped == ("edge0", "edge1") and m.area == pytest.approx(4.5e-4)


def _defaults() -> dict:
    return {k: v[1] for k, v in config.SCHEMA["membrane"].items()}


BAD = [
    (  # an edge of no length: gmsh could not draw the outline (a traceback before)
        {"shape": "polygon", "outline_mm": [[-20, -20], [20, -20], [20, -20], [20, 20]]},
        "membrane.outline_mm",
        "must not repeat a point: points 1 and 2 are the same",
    ),
    (
        {"shape": "polygon", "outline_mm": [[0, 0], [10, 10], [10, 0], [0, 10]]},
        "membrane.outline_mm",
        "must be a simple polygon; it intersects itself",
    ),
    (
        {"holes": [{"center_mm": [30.0, 0.0], "radius_mm": 2.0}]},
        "membrane.holes",
        "hole 0 must lie inside the outline; it lies outside",
    ),
    (
        {"holes": [{"outline_mm": [[15, -2], [25, -2], [25, 2]]}]},
        "membrane.holes",
        "hole 0 must lie inside the outline; it crosses or touches it",
    ),
    (
        {"shape": "circle", "holes": [{"center_mm": [0, 0], "radius_mm": 3}] * 2},
        "membrane.holes",
        "hole 1 must not overlap or touch hole 0",
    ),
    ({"clamped": []}, "membrane.clamped", "at least one boundary part must be clamped"),
    ({"clamped": ["holes"]}, "membrane.clamped", "at least one boundary part must be clamped"),
    ({"clamped": ["topp"]}, "membrane.clamped", "names no boundary part; allowed: outer"),
    ({"clamped": [3]}, "membrane.clamped", "only allowed with a polygon outline"),
    ({"clamped": [{"box_mm": [0, 0, 1, 1]}]}, "membrane.clamped", "holds none"),
    ({"prestretch": [3.0, 0.5]}, "membrane.prestretch", "must lie in [1, 10]"),
    ({"shape": "circle", "side_mm": 30.0}, "membrane.side_mm", "only used with"),
    ({"shape": "polygon"}, "membrane.shape", "must have exactly one of membrane.outline_mm"),
    ({"shape": "polygon", "dxf": "none.dxf"}, "membrane.dxf", "must exist"),
    # a target outside a circle (inside its bounding box) or on its boundary
    ({"shape": "circle", "radius_mm": 2.0}, "targets[0].point_mm", "circle of radius 2 mm"),
]


@pytest.mark.parametrize(("membrane", "key", "message"), BAD)
def test_bad_geometry_is_named(membrane, key, message):
    with pytest.raises(config.ConfigError) as err:
        config.from_dict(_raw(**membrane))
    text = str(err.value)
    assert text.startswith(f"config key '{key}' = ") and message in text, text


def test_dxf_without_closed_polyline_on_the_layer_exits_2(tmp_path, capsys):
    import ezdxf

    doc = ezdxf.new("R2010", setup=False)
    msp = doc.modelspace()
    msp.add_lwpolyline([(0, 0), (10, 0), (10, 10)], close=True, dxfattribs={"layer": "OTHER"})
    msp.add_lwpolyline([(0, 0), (10, 0), (10, 10)], close=False, dxfattribs={"layer": "FRAME"})
    doc.saveas(tmp_path / "outline.dxf")
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        'name = "x"\n[membrane]\nshape = "polygon"\ndxf = "outline.dxf"\n'
        "[[targets]]\npoint_mm = [5, 2]\ndirection = [1, 0]\n"
    )
    assert main(["solve", str(cfg)]) == 2  # the DXF path is relative to the config file
    err = capsys.readouterr().err
    assert "membrane.dxf" in err and "has an open curve on layer 'FRAME'" in err
    assert "LWPOLYLINE" in err and "Traceback" not in err
    msp.delete_entity(msp.query("LWPOLYLINE[layer=='FRAME']").first)
    msp.add_text("a label", dxfattribs={"layer": "FRAME"})
    doc.saveas(tmp_path / "outline.dxf")
    assert main(["solve", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "membrane.dxf" in err and "no closed polyline on layer 'FRAME'" in err
    assert "(layers with curves: OTHER)" in err and "membrane.dxf_layer names the layer" in err
    assert "(layers with curves: OTHER)" in err and "Traceback" not in err


# -- DXF outlines ------------------------------------------------------------------------
def test_dxf_outline_round_trip(tmp_path):
    holes = [
        geometry.hole_ring({"points": [(-0.01, -0.004), (-0.004, -0.004), (-0.007, 0.003)]}),
        geometry.hole_ring({"center": (0.006, 0.002), "radius": 0.003}),
    ]
    pentagon = [(-0.02, -0.01), (0.015, -0.012), (0.02, 0.008), (0.0, 0.02), (-0.018, 0.01)]
    m = geometry.polygon(pentagon, holes=holes)
    path = geometry.write_outline(m, tmp_path / "outline.dxf")
    back = geometry.read_outline(path, clamped=[0, 2])
    assert back.clamped == ("edge0", "edge2") and len(back.holes) == 2
    np.testing.assert_allclose(back.outline.points, pentagon, rtol=0, atol=1e-15)
    # the circle comes back as the 256-gon written for it
    gon = 0.5 * 256 * 0.003**2 * np.sin(2 * np.pi / 256)
    written = m.outline.area - holes[0].area - gon
    assert back.area == pytest.approx(written, rel=1e-12)
    exact = geometry.polygon(pentagon, holes=holes[:1])
    again = geometry.read_outline(geometry.write_outline(exact, tmp_path / "b.dxf"))
    assert again.area == pytest.approx(exact.area, rel=1e-6)
    # read through the config: the path relative to the config's folder, edges by index
    raw = {"name": "t", "membrane": {"shape": "polygon", "dxf": "b.dxf", "clamped": [1]}}
    table = config.membrane.parse(
        {**_defaults(), **raw["membrane"]}, raw["membrane"], base=tmp_path
    )
    assert table.area == pytest.approx(exact.area, rel=1e-6) and table.clamped == ("edge1",)


def _cad_rounded_rectangle(path, primitives: bool, open_piece: bool = False):
    """A CAD program's drawing (mm, layer FRAME): a 50 x 30 rectangle with corners of radius
    5 as one closed polyline with arcs (bulges) or as LINEs and ARCs, a CIRCLE hole of
    radius 3 at (-12, 0); ``open_piece``: a line that closes nothing."""
    import ezdxf

    doc = ezdxf.new("R2010")
    msp = doc.modelspace()
    on = {"layer": "FRAME"}
    corners = [((20, -10), -90), ((20, 10), 0), ((-20, 10), 90), ((-20, -10), 180)]
    if primitives:
        for k, ((cx, cy), start) in enumerate(corners):
            msp.add_arc((cx, cy), 5.0, start, start + 90, dxfattribs=on)
            (nx, ny), nstart = corners[(k + 1) % 4]
            a, b = math.radians(start + 90), math.radians(nstart)
            line = (cx + 5 * math.cos(a), cy + 5 * math.sin(a))
            msp.add_line(line, (nx + 5 * math.cos(b), ny + 5 * math.sin(b)), dxfattribs=on)
    else:
        bulge = math.tan(math.pi / 8)  # a quarter circle
        points = [
            (-20, -15, 0, 0, 0),
            (20, -15, 0, 0, bulge),
            (25, -10, 0, 0, 0),
            (25, 10, 0, 0, bulge),
            (20, 15, 0, 0, 0),
            (-20, 15, 0, 0, bulge),
            (-25, 10, 0, 0, 0),
            (-25, -10, 0, 0, bulge),
        ]
        msp.add_lwpolyline(points, format="xyseb", close=True, dxfattribs=on)
    msp.add_circle((-12, 0), 3.0, dxfattribs=on)
    if open_piece:
        msp.add_line((0, -5), (8, 2), dxfattribs=on)
    msp.add_text("not the membrane", dxfattribs=on)
    doc.saveas(path)
    return path


@pytest.mark.parametrize("primitives", [False, True], ids=["bulges", "lines-and-arcs"])
def test_a_cad_outline_with_arcs_and_a_circle_hole(tmp_path, primitives):
    """The arcs are cut into chords within FLATTEN_MM (they were read as straight: an
    octagon of 1450 mm^2 for 1478.5), the circle is a hole (it was left out) and exact; lines and
    arcs drawn end to end are the same outline."""
    path = _cad_rounded_rectangle(tmp_path / "cad.dxf", primitives)
    m = geometry.read_outline(path)
    rounded = 50 * 30 - (4 - math.pi) * 25  # mm^2
    hole = math.pi * 9
    (circle,) = m.holes
    assert circle.is_circle and circle.radius == pytest.approx(3e-3, rel=1e-12)
    assert circle.center == pytest.approx((-12e-3, 0.0), abs=1e-15)
    # a chord of a 5 mm arc within 0.01 mm of it cuts (2/3) 0.01 mm of its length off
    cut = 4 * (2 / 3) * geometry.dxf.FLATTEN_MM * (math.pi / 2 * 5)
    assert 0.0 < rounded - hole - m.area * 1e6 <= cut
    sagitta = shapely.Polygon(m.outline.points).exterior.distance(
        shapely.Point(-20e-3 - 5e-3 * math.cos(math.pi / 4), 10e-3 + 5e-3 * math.sin(math.pi / 4))
    )
    assert sagitta <= geometry.dxf.FLATTEN_MM * 1e-3
    # the bounding box is the drawing's: the straight sides are kept
    assert m.bounds == pytest.approx((-25e-3, -15e-3, 25e-3, 15e-3), abs=1e-12)


def test_an_open_curve_on_the_outlines_layer_is_refused(tmp_path):
    path = _cad_rounded_rectangle(tmp_path / "cad.dxf", True, open_piece=True)
    with pytest.raises(geometry.GeometryError, match="has an open curve on layer 'FRAME'") as err:
        geometry.read_outline(path)
    assert "from (0, -5) mm, (8, 2) mm" in str(err.value) and "LINE" in str(err.value)


def test_the_mask_writers_frame_reads_as_an_outline(tmp_path):
    """A mask DXF (app.mask, layer FRAME: the membrane's edge) is a membrane outline."""
    from dea_fenicsx.app.mask import Mask, write_dxf

    ring = np.array([[-5.0, -5.0], [5.0, -5.0], [5.0, 5.0], [-5.0, 5.0], [-5.0, -5.0]])
    path = write_dxf(Mask("reference", outers=[ring], frame_half_mm=15.0), tmp_path / "m.dxf")
    assert geometry.read_outline(path).area == pytest.approx(9e-4, rel=1e-12)
    assert geometry.read_outline(path, layer="ELECTRODE").area == pytest.approx(1e-4, rel=1e-12)
    with pytest.raises(geometry.GeometryError, match="no closed polyline on layer 'X'"):
        geometry.read_outline(path, layer="X")


@pytest.mark.parametrize(
    ("units", "scale", "mm_per_unit"),
    [
        (1, 1 / 25.4, 25.4),  # inches: a 60 x 30 mm plate drawn as 2.362 x 1.181 in
        (5, 0.1, 10.0),  # centimetres
        (6, 1e-3, 1000.0),  # metres, as its coordinates say (0.06 m across)
        (6, 1.0, 1.0),  # metres by ezdxf's default, the coordinates in mm (60 across)
        (4, 1.0, 1.0),  # millimetres
        (0, 1.0, 1.0),  # unitless: millimetres
    ],
)
def test_a_dxf_outline_is_read_in_its_units(tmp_path, units, scale, mm_per_unit):
    """A CAD drawing in inches or centimetres ($INSUNITS) is the membrane it draws, not one
    25.4 or 10 times smaller; its arcs are cut within FLATTEN_MM in millimetres. A rounded
    60 x 30 mm rectangle (5 mm corners) with a 3 mm hole (a CIRCLE)."""
    import ezdxf

    doc = ezdxf.new("R2010")
    doc.units = units
    msp = doc.modelspace()
    on = {"layer": "FRAME"}
    corners = [(25, -10, 270), (25, 10, 0), (-25, 10, 90), (-25, -10, 180)]
    for cx, cy, start in corners:
        msp.add_arc((cx * scale, cy * scale), 5 * scale, start, start + 90, dxfattribs=on)
    for a, b in [((30, -10), (30, 10)), ((25, 15), (-25, 15)), ((-30, 10), (-30, -10))]:
        msp.add_line(np.multiply(a, scale), np.multiply(b, scale), dxfattribs=on)
    msp.add_line((-25 * scale, -15 * scale), (25 * scale, -15 * scale), dxfattribs=on)
    msp.add_circle((10 * scale, 0.0), 3 * scale, dxfattribs=on)
    path = tmp_path / "outline.dxf"
    doc.saveas(path)
    saved = ezdxf.readfile(str(path))
    assert geometry.dxf.mm_per_unit(saved, 60 * scale) == pytest.approx(mm_per_unit, rel=1e-9)
    m = geometry.read_outline(path)
    x0, y0, x1, y1 = m.bounds
    assert (x1 - x0, y1 - y0) == (pytest.approx(0.060, rel=1e-9), pytest.approx(0.030, rel=1e-9))
    rounded = 60 * 30 - (4 - np.pi) * 5**2 - np.pi * 3**2  # mm^2
    assert m.area * 1e6 == pytest.approx(rounded, rel=1e-4)  # chords within 0.01 mm
    assert m.holes[0].radius == pytest.approx(3e-3, rel=1e-9)
