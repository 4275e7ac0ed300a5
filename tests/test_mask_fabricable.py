"""The masks a person cuts are fabricable (issue 31): Cases I-III in both area modes with
``design.min_feature_mm = 1``, ``min_area_mm2 = 10`` and ``wiring = true``, optimised to the
stop rule on the default mesh (the six runs once, about 2 minutes serial), each
``mask.dxf`` read back with ezdxf and shapely alone, independently of ``app.maskcheck``:

- every polygon of the electrode and of its complement in the frame keeps its area under
  an opening and a closing by the radius ``r = min_feature / 2`` up to corner rounding;
- no island and no hole below ``min_area_mm2``; every island touches the clamped frame.

The frame is open to both sides: a disk may reach past it (the electrode is painted on under
the frame, where it is wired), so the angle at which a contour meets the frame is no wedge.

The tolerance. A polygon with no part narrower than ``2 r`` loses to an opening only the
tips of its convex vertices: a vertex turning by ``delta`` loses ``r^2 (tan(delta / 2) -
delta / 2)`` (the region between its two edges and the disk of radius ``r`` tangent to
both), and shapely's dilation draws the disk's arc there by chords, which miss at most
``r^2 (delta - sin delta) / 2``, about twice that again (one chord; ``QUAD_SEGS`` = 64 to
the quarter circle makes it 2 / n^2 of it with n chords). So the tolerance is three times
the sum of the vertices' tips (closing: the concave vertices'). Vertices turning by more
than a right angle contribute nothing: a corner sharper than that is a feature to fail.
On the six masks the opening and closing change each polygon by 1.01-1.26 times the sum
of its tips (at most 0.026 mm^2, Case III's gaps); the 2e-4 mm neck Case I's 1 mm mask had
before the frame snap (``polylines.snap``) lost 0.44 mm^2 against a tolerance of 0.003, the
hand-made 0.5 mm neck 2.57 mm^2 against 0.32.
"""

from __future__ import annotations

import json
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import ezdxf
import numpy as np
import pytest
import shapely

from dea_fenicsx import config
from dea_fenicsx.app.run import optimize_case

MIN_FEATURE_MM = 1.0
MIN_AREA_MM2 = 10.0
QUAD_SEGS = 64
#: An island is wired when it comes this close to the frame (mm): the mask's vertices on
#: the frame lie on it exactly (snapped), so this is round-off of the shapely distance.
TOUCH_MM = 1e-9
RUNS = [(case, mode) for case in ("case1", "case2", "case3") for mode in ("equal", "at-most")]


def read_mask(path: Path) -> tuple[shapely.Geometry, shapely.Polygon]:
    """The electrode (ELECTRODE and HOLES polylines by the even-odd rule) and the frame of
    a mask DXF (mm)."""
    electrode, frame = shapely.Polygon(), None
    for e in ezdxf.readfile(str(path)).modelspace().query("LWPOLYLINE"):
        ring = shapely.Polygon([(p[0], p[1]) for p in e.get_points("xy")])
        if e.dxf.layer == "FRAME":
            frame = ring
        elif e.dxf.layer in ("ELECTRODE", "HOLES"):
            electrode = electrode.symmetric_difference(ring)
    assert frame is not None, f"{path}: no FRAME polyline"
    return electrode, frame


def polygons(g: shapely.Geometry) -> list[shapely.Polygon]:
    """The polygons of a (multi)polygon or collection."""
    return [p for p in getattr(g, "geoms", [g]) if isinstance(p, shapely.Polygon) and p.area > 0]


def opened(s: shapely.Geometry, frame: shapely.Polygon, r: float) -> shapely.Geometry:
    """The opening of ``s`` by a disk of radius ``r`` within ``frame``, the outside of the
    frame counted as ``s`` (a disk may reach past the frame)."""
    band = shapely.box(*np.add(frame.bounds, [-4 * r, -4 * r, 4 * r, 4 * r])).difference(frame)
    out = s.union(band).buffer(-r, quad_segs=QUAD_SEGS).buffer(r, quad_segs=QUAD_SEGS)
    return out.intersection(frame)


def tips(poly: shapely.Polygon, frame: shapely.Polygon, r: float, convex: bool) -> float:
    """The area an opening (``convex``) or a closing by ``r`` takes off or adds at the
    vertices of ``poly`` off the frame turning by at most a right angle (module
    docstring)."""
    total = 0.0
    for k, ring in enumerate((poly.exterior, *poly.interiors)):
        c = np.asarray(ring.coords)[:-1]
        a, b = c - np.roll(c, 1, axis=0), np.roll(c, -1, axis=0) - c
        turn = np.arctan2(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], np.sum(a * b, axis=1))
        # a left turn is convex on a counter-clockwise exterior, concave on such a hole
        sign = (1.0 if ring.is_ccw else -1.0) * (1.0 if k == 0 else -1.0)
        delta = sign * turn * (1.0 if convex else -1.0)
        off = shapely.distance(shapely.points(c), frame.exterior) > TOUCH_MM
        d = delta[(delta > 0) & (delta <= 0.5 * np.pi) & off]
        total += float(np.sum(r * r * (np.tan(0.5 * d) - 0.5 * d)))
    return total


def fabrication_faults(path: Path, min_feature_mm: float, min_area_mm2: float) -> list[str]:
    """What keeps a mask DXF from being cut and wired (module docstring); empty: none."""
    electrode, frame = read_mask(path)
    r = 0.5 * min_feature_mm
    faults = []
    for name, region in (("electrode", electrode), ("gap", frame.difference(electrode))):
        for p in polygons(region):
            where = f"{name} part of {p.area:.3f} mm^2 at {p.representative_point().wkt}"
            lost = p.difference(opened(p, frame, r)).area
            gained = frame.difference(opened(frame.difference(p), frame, r)).difference(p).area
            floor = 1e-9 * p.area  # round-off of the overlays
            if lost > 3 * tips(p, frame, r, convex=True) + floor:
                faults.append(f"{where}: narrower than {min_feature_mm} mm (opening -{lost:.3g})")
            if gained > 3 * tips(p, frame, r, convex=False) + floor:
                faults.append(f"{where}: a notch under {min_feature_mm} mm (closing +{gained:.3g})")
    for island in polygons(electrode):
        if island.area < min_area_mm2:
            faults.append(f"island of {island.area:.3f} mm^2")
        faults += [
            f"hole of {h.area:.3f} mm^2"
            for h in map(shapely.Polygon, island.interiors)
            if h.area < min_area_mm2
        ]
        if island.distance(frame.exterior) > TOUCH_MM:
            faults.append(f"island of {island.area:.3f} mm^2 not wired to the frame")
    return faults


def _optimise(case: str, mode: str, folder: Path) -> None:
    """One of the six runs (in a worker process of ``runs``)."""
    keys = {
        "design.min_feature_mm": MIN_FEATURE_MM,
        "design.min_area_mm2": MIN_AREA_MM2,
        "design.wiring": True,
        "optimization.area_constraint": mode,
    }
    optimize_case(config.load(case, overrides=keys), folder, quiet=True, pictures=False)


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[tuple[str, str], Path]:
    """The six optimisations, to the stop rule, default mesh and grid; their run folders.
    Two at a time, one on each core (serial runs, each in a fresh process: the suite's
    longest set-up when run one after the other)."""
    root = tmp_path_factory.mktemp("fabricable")
    out = {(case, mode): root / f"{case}-{mode}" for case, mode in RUNS}
    spawn = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=2, mp_context=spawn) as pool:
        for done in [pool.submit(_optimise, *key, folder) for key, folder in out.items()]:
            done.result()  # a failed run raises here
    return out


@pytest.mark.slow
@pytest.mark.parametrize(("case", "mode"), RUNS)
def test_the_mask_passes_the_independent_check(runs, case, mode):
    folder = runs[case, mode]
    result = json.loads((folder / "result.json").read_text())
    assert fabrication_faults(folder / "mask.dxf", MIN_FEATURE_MM, MIN_AREA_MM2) == []
    check = result["mask_check"]
    assert check["pass"], check
    assert (check["min_feature_mm"], check["min_area_mm2"]) == (MIN_FEATURE_MM, MIN_AREA_MM2)


def _hand_made_mask(path: Path, neck_mm: float) -> Path:
    """A prestretched Case I mask (frame half side 60 mm) drawn by hand: a strip on the
    left frame and a disk of radius 8 mm joined to it by a 5 mm long neck."""
    strip = shapely.box(-60, -10, -20, 10)
    neck = shapely.box(-20.1, -0.5 * neck_mm, -14.9, 0.5 * neck_mm)
    disk = shapely.Point(-7.0, 0.0).buffer(8.0, quad_segs=32)
    electrode = shapely.union_all([strip, neck, disk])
    assert electrode.geom_type == "Polygon" and not electrode.interiors
    doc = ezdxf.new("R2010")
    msp = doc.modelspace()
    rings = [("ELECTRODE", electrode.exterior), ("FRAME", shapely.box(-60, -60, 60, 60).exterior)]
    for layer, ring in rings:
        pts = np.asarray(ring.coords)[:-1].tolist()
        msp.add_lwpolyline(pts, close=True, dxfattribs={"layer": layer})
    doc.saveas(path)
    return path


@pytest.mark.parametrize(("neck_mm", "fails"), [(0.5, True), (3.0, False)])
def test_a_hand_made_neck_under_the_minimum_fails(tmp_path, neck_mm, fails):
    faults = fabrication_faults(_hand_made_mask(tmp_path / "m.dxf", neck_mm), 1.0, 10.0)
    assert bool(faults) is fails, faults
    if fails:  # the neck itself: 0.5 mm x 5 mm goes, the strip and the disk stay
        assert any("narrower than 1.0 mm" in f for f in faults)


@pytest.mark.parametrize(("inside_mm", "fails"), [(7e-15, True), (0.0, False)])
def test_a_contact_vertex_inside_the_frame_by_round_off_fails(tmp_path, inside_mm, fails):
    """Case I's 1 mm mask before the snap: where the contour meets the frame at 37 degrees
    the vertex lay 7e-15 mm inside it, and the electrode's edge along the frame with it."""
    top = 60.0 - inside_mm
    corner = (-24.885, top)  # the contour leaves the frame here, at 37 degrees to it
    tip = (corner[0] - 40.0 * np.cos(np.radians(37)), top - 40.0 * np.sin(np.radians(37)))
    electrode = [(-60.0, -60.0), (-40.0, -60.0), tip, corner, (-60.0, 60.0)]
    doc = ezdxf.new("R2010")
    msp = doc.modelspace()
    msp.add_lwpolyline(electrode, close=True, dxfattribs={"layer": "ELECTRODE"})
    frame = [(-60.0, -60.0), (60.0, -60.0), (60.0, 60.0), (-60.0, 60.0)]
    msp.add_lwpolyline(frame, close=True, dxfattribs={"layer": "FRAME"})
    doc.saveas(tmp_path / "m.dxf")
    faults = fabrication_faults(tmp_path / "m.dxf", 1.0, 10.0)
    assert bool(faults) is fails, faults


def test_an_unwired_island_and_a_small_hole_fail(tmp_path):
    path = tmp_path / "m.dxf"
    doc = ezdxf.new("R2010")
    msp = doc.modelspace()
    shapes = [
        ("ELECTRODE", shapely.box(-60, -20, -10, 20)),
        ("HOLES", shapely.Point(-30, 0).buffer(1.5, quad_segs=32)),  # 7.1 mm^2
        ("ELECTRODE", shapely.Point(20, 0).buffer(5.0, quad_segs=32)),  # off the frame
        ("FRAME", shapely.box(-60, -60, 60, 60)),
    ]
    for layer, shape in shapes:
        pts = np.asarray(shape.exterior.coords)[:-1].tolist()
        msp.add_lwpolyline(pts, close=True, dxfattribs={"layer": layer})
    doc.saveas(path)
    faults = fabrication_faults(path, 1.0, 10.0)
    assert any(f.startswith("hole of 7.0") for f in faults), faults
    assert any(f.endswith("not wired to the frame") for f in faults), faults
    assert not any("narrower" in f or "notch" in f for f in faults), faults
