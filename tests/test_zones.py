"""Keep-out and keep-in zones of the electrode (``[[design.keep_out]]``,
``[[design.keep_in]]``): read and refused naming their key, held by the level-set grid
(``Grid.hold``), counted by the area fraction, and respected by an optimisation's final
design, its sharp outline and the state's smoothed electrode."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from mpi4py import MPI

from dea_fenicsx import cases, config, levelset
from dea_fenicsx.app.cli import main
from dea_fenicsx.geometry import zones
from dea_fenicsx.optim import Optimizer
from dea_fenicsx.optim.analysis import Problem

# where the circle case's free design (8 iterations, small settings) is electroded (a disk
# by 100 %) and where it is not (a square by 2 %)
KEEP_OUT = [{"center_mm": [4.0, 0.0], "radius_mm": 3.0}]
KEEP_IN = [{"outline_mm": [[10.0, -2.0], [14.0, -2.0], [14.0, 2.0], [10.0, 2.0]]}]


def _circle(**overrides) -> config.Config:
    small = {"mesh.n": 12, "levelset.grid": 41, "levelset.smoothing_mm": 1.5}
    return config.load("circle", overrides={**small, **overrides})


def test_zones_are_read_in_metres_and_round_trip_config_json():
    from dea_fenicsx.app.report import config_from_dict

    cfg = _circle(**{"design.keep_out": KEEP_OUT, "design.keep_in": KEEP_IN})
    out, kin = cfg.zones
    assert out.kind == "keep_out" and out.ring.center == (0.004, 0.0)
    assert out.ring.radius == pytest.approx(0.003)
    assert kin.kind == "keep_in" and kin.ring.points[1] == pytest.approx((0.014, -0.002))
    assert config_from_dict(cfg.as_dict()).zones == cfg.zones
    # without zones the config's record keeps its layout
    assert "zones" not in config.load("circle").as_dict()


BAD = [
    (
        {"design.keep_in": [{"center_mm": [19.0, 0.0], "radius_mm": 3.0}]},
        "design.keep_in",
        "keep-in zone 0 must lie inside the membrane",
    ),
    (
        {"design.keep_in": KEEP_IN, "design.keep_out": [{"center_mm": [12, 0], "radius_mm": 1}]},
        "design.keep_in",
        "keep-in zone 0 overlaps or touches keep-out zone 0",
    ),
    (  # the circle's radius is 20 mm: the zone keeps nothing clear (accepted before)
        {"design.keep_out": [{"center_mm": [50.0, 0.0], "radius_mm": 3.0}]},
        "design.keep_out",
        "keep-out zone 0 must meet the membrane",
    ),
    (
        {"design.keep_out": [{"outline_mm": [[0, 0], [5, 5], [5, 0], [0, 5]]}]},
        "design.keep_out",
        "the outline of keep-out zone 0 must be a simple polygon; it intersects itself",
    ),
    (
        {"design.keep_out": [{"center_mm": [0, 0], "radius_mm": -1.0}]},
        "design.keep_out",
        "keep-out zone 0: radius_mm must be a positive number",
    ),
    (
        {"design.keep_out": [{"center_mm": [0, 0], "radius_mm": 16.0}]},
        "optimization.area_fraction",
        # 1 - (17.5 / 20)^2 = 0.2344 (the disk grown by the 1.5 mm smoothing)
        "the area fraction must be below 0.234",
    ),
    (
        {"design.keep_in": [{"center_mm": [0, 0], "radius_mm": 15.0}]},
        "optimization.area_fraction",
        "the area fraction must be above 0.68",  # (16.5 / 20)^2 = 0.681
    ),
]


@pytest.mark.parametrize(("overrides", "key", "message"), BAD)
def test_bad_zones_are_named(overrides, key, message):
    with pytest.raises(config.ConfigError) as err:
        _circle(**overrides)
    text = str(err.value).split(": ", 1)[1]
    assert text.startswith(f"config key '{key}' = ") and message in text, text


def test_a_keep_in_zone_over_a_hole_exits_2(tmp_path, capsys):
    path = tmp_path / "c.toml"
    path.write_text(
        'name = "z"\n[membrane]\nshape = "circle"\n[[membrane.holes]]\ncenter_mm = [-12, 0]\n'
        "radius_mm = 2\n[[targets]]\npoint_mm = [8, 0]\ndirection = [1, 0]\n"
        "[[design.keep_in]]\ncenter_mm = [-12, 0]\nradius_mm = 4\n"
    )
    assert main(["solve", str(path)]) == 2
    err = capsys.readouterr().err
    assert "config key 'design.keep_in'" in err and "over a hole" in err
    assert "Traceback" not in err


def test_a_keep_in_zone_names_its_electrode_with_several_and_only_then():
    with pytest.raises(config.ConfigError, match="keep-in zone 0 must name its electrode"):
        config.load("positioner", overrides={"design.keep_in": KEEP_IN})
    named = [{**KEEP_IN[0], "electrode": "A"}]
    with pytest.raises(config.ConfigError, match="only used with several"):
        _circle(**{"design.keep_in": named})
    close = [
        {"center_mm": [0.0, 10.0], "radius_mm": 2.0, "electrode": "A"},
        {"center_mm": [0.0, 5.0], "radius_mm": 2.0, "electrode": "B"},
    ]
    with pytest.raises(config.ConfigError, match="keep-in zones 0 .A. and 1 .B. must be"):
        config.load("positioner", overrides={"design.keep_in": close})


# the positioner's pads: A's where the free A does not go (top right), B's inside A's strip
PADS = [
    {"center_mm": [12.0, 12.0], "radius_mm": 2.0, "electrode": "A"},
    {"center_mm": [-14.0, 12.0], "radius_mm": 2.0, "electrode": "B"},
]


@pytest.mark.mpi
def test_several_electrodes_cover_their_own_keep_in_zones_and_keep_the_gap_from_others():
    """The positioner with a contact pad per electrode, where the free design puts none
    of it (A's pad) or the other electrode (B's, in A's strip): every accepted design
    covers each pad with its electrode, keeps the other one the gap away, holds the
    areas."""
    small = {"mesh.n": 16, "levelset.grid": 41, "levelset.smoothing_mm": 1.5}
    cfg = config.load("positioner", overrides={**small, "design.keep_in": PADS})
    problem = Problem.build(cfg, MPI.COMM_WORLD)
    designs = []
    result = Optimizer(problem).run(max_iter=3, callback=lambda row, phi: designs.append(phi))
    grid = problem.grid
    gap = cases.design_gap(cfg, grid)
    pads = [z.ring.polygon for z in cfg.zones]
    for phis in [*designs, result.phi]:
        assert levelset.min_gap(list(phis)) >= gap * (1 - 1e-9)
        outlines = [
            shapely.union_all([shapely.Polygon(o, h) for o, h in levelset.polygons(p, grid)])
            for p in phis
        ]
        for e, (own, other) in enumerate(((0, 1), (1, 0))):
            assert outlines[e].buffer(1e-9).covers(pads[own])
            assert outlines[e].distance(pads[other]) >= cfg.reference_gap
    for e in ("A", "B"):
        assert result.history[-1][f"area_{e}"] == pytest.approx(0.3, rel=0.005)


def test_the_grid_holds_the_level_set_and_the_area_counts_the_zones():
    """The bounds are the zones' signed distances with the smoothing as margin; ``hold``
    is idempotent; the whole membrane electroded is the free area (closed form)."""
    cfg = _circle(**{"design.keep_out": KEEP_OUT, "design.keep_in": KEEP_IN})
    grid = cases.membrane_grid(cfg)
    eps = cfg.smoothing
    full = np.full(grid.shape, 1.0)
    held = grid.hold(full)
    np.testing.assert_array_equal(grid.hold(held), held)
    d = np.hypot(grid.X - 0.004, grid.Y) - 0.003  # outside the disk positive
    inside = d < 0
    np.testing.assert_allclose(held[inside], np.minimum(1.0, d[inside] - eps))
    assert np.all(held[inside] <= -eps)
    empty = grid.hold(np.full(grid.shape, -1.0))
    square = (np.abs(grid.X - 0.012) <= 0.002) & (np.abs(grid.Y) <= 0.002)
    assert np.all(empty[square] >= eps)
    # the membrane's area fractions: all of it less the grown disk, none of it the grown
    # keep-in square (its corners rounded by the margin)
    r = 0.003 + eps
    disk = np.pi * 0.02**2
    assert cases.area_fraction(cfg, grid, full) == pytest.approx(1 - r**2 / 0.02**2, rel=5e-3)
    kin = 0.004**2 + 4 * 0.004 * eps + np.pi * eps**2
    assert cases.area_fraction(cfg, grid, -full) == pytest.approx(kin / disk, rel=2e-2)
    assert zones.areas(cfg.membrane, cfg.zones, eps) == pytest.approx(
        (kin, disk - np.pi * r**2), rel=1e-3
    )


@pytest.mark.mpi
def test_an_optimisation_respects_the_zones():
    """A few iterations on the circle with a keep-out disk where the free design puts
    electrode and a keep-in square where it puts almost none: every
    accepted design, its sharp outline and the state's electrode respect both."""
    cfg = _circle(**{"design.keep_out": KEEP_OUT, "design.keep_in": KEEP_IN})
    problem = Problem.build(cfg, MPI.COMM_WORLD)
    designs = []
    result = Optimizer(problem).run(max_iter=8, callback=lambda row, phi: designs.append(phi))
    assert len(result.history) == 8 and result.history[-1]["objective_mm"] > 0
    grid = problem.grid
    keep_out, keep_in = (z.ring.polygon for z in cfg.zones)
    for phi in [*designs, result.phi]:
        np.testing.assert_array_equal(grid.hold(phi), phi)
        electrode = shapely.union_all(
            [shapely.Polygon(outer, holes) for outer, holes in levelset.polygons(phi, grid)]
        )
        assert electrode.intersection(keep_out).area == 0.0
        assert electrode.buffer(1e-9).covers(keep_in)
    # the mask (reference configuration, mm) carries the zones and respects them
    from dea_fenicsx.app import mask

    m = mask.electrode_mask(grid, result.phi, cfg, "reference")
    assert [k for k, _ in m.zones_mm] == ["keep_out", "keep_in"]
    drawn = shapely.union_all([shapely.Polygon(r) for r in m.outers])
    assert drawn.intersection(shapely.Polygon(m.zones_mm[0][1])).area == 0.0
    assert drawn.buffer(1e-6).covers(shapely.Polygon(m.zones_mm[1][1]))
    # the smoothed electrode of the state: 0 over the keep-out disk, 1 over the keep-in one
    problem.set_levelset(result.phi)
    eta = problem.state.design
    X = eta.function_space.tabulate_dof_coordinates()[:, :2]
    values = levelset.heaviside(eta.x.array, cfg.smoothing)
    out = np.hypot(X[:, 0] - 0.004, X[:, 1]) < 0.003
    kin = (np.abs(X[:, 0] - 0.012) < 0.002) & (np.abs(X[:, 1]) < 0.002)
    assert np.all(values[out] == 0.0) and np.all(values[kin] == 1.0)
