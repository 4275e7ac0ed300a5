"""The fabricable design (issue 31): opening and closing against closed forms, islands and
holes against the mask's own polygons, the wiring to the terminals, the clean-up, the
``[design]`` keys' bad values, and the loop: every accepted design holds the minimum
area and the wiring, on two ranks as on one."""

from __future__ import annotations

import numpy as np
import pytest
from mpi4py import MPI

from dea_fenicsx import cases, config, levelset
from dea_fenicsx.config import ConfigError
from dea_fenicsx.levelset import features

GRID = levelset.Grid.square(0.02, 161)  # 0.25 mm
MM = 1e-3


def _frame(grid: levelset.Grid) -> np.ndarray:
    """The distance of the nodes to the square's frame."""
    X, Y = grid.X, grid.Y
    return np.minimum.reduce([grid.x[-1] - X, X - grid.x[0], grid.y[-1] - Y, Y - grid.y[0]])


def _square(half: float, cx: float = 0.0, cy: float = 0.0) -> np.ndarray:
    return levelset.reinitialize(half - np.maximum(np.abs(GRID.X - cx), np.abs(GRID.Y - cy)), GRID)


def test_opening_rounds_a_squares_corners_to_the_closed_form():
    # the opening of a square of side a by a disk of radius r: a^2 - (4 - pi) r^2
    a, r = 16 * MM, 3 * MM
    opened = features.opening(_square(a / 2), GRID, r)
    expected = a**2 - (4 - np.pi) * r**2
    # fast marching 12 spacings out from the eroded square errs by ~0.06 spacings (0.4 %
    # of the area here; the exact distance gives 0.02 %); without the rounding the area
    # would be 0.6 % larger
    assert levelset.exact_area(opened, GRID) == pytest.approx(expected, rel=5e-3)
    assert levelset.exact_area(opened, GRID) < a**2 * (1 - 4e-3)
    # the closing of the square's complement is the same: the hole's corners fill
    closed = features.closing(-_square(a / 2), GRID, r)
    hole = GRID.total_area - levelset.exact_area(closed, GRID)
    assert hole == pytest.approx(expected, rel=5e-3)
    # a disk wider than the radius is (nearly) unchanged: no feature below 2 r
    disk = 5 * MM - np.hypot(GRID.X, GRID.Y)
    assert features.narrow_area(disk, GRID, 2 * MM) < 1e-3 * np.pi * 25 * MM**2


def test_open_close_removes_what_is_narrower_than_the_minimum_feature():
    disk = 6 * MM - np.hypot(GRID.X - 5 * MM, GRID.Y)
    strip = 0.4 * MM - np.abs(GRID.Y - 12 * MM)  # an electrode 0.8 mm wide
    # a gap 0.6 mm wide through the disk, not through the strip
    slit = np.minimum(0.3 * MM - np.abs(GRID.X - 5 * MM), 8 * MM - np.abs(GRID.Y))
    phi = np.minimum(np.maximum(disk, strip), -slit)
    kept = features.open_close(phi, GRID, 0.25 * MM)  # 0.5 mm: nothing is narrower
    assert features.islands(kept, GRID).count == 3  # two halves of the disk, the strip
    gone = features.open_close(phi, GRID, 0.5 * MM)  # 1 mm: strip and slit go
    isl = features.islands(gone, GRID)
    assert isl.count == 1
    # the slit closed but for the notches where it met the edge (a few r^2), the strip
    # gone: the disk alone is 113.1 mm^2 on the grid, with the slit 105.8 mm^2
    assert 109.5 * MM**2 < isl.areas[0] < np.pi * 36 * MM**2
    assert features.narrow_area(gone, GRID, 0.5 * MM) < 1e-3 * isl.areas[0]


def test_islands_and_holes_are_the_polygons_of_the_mask():
    # a random design: the islands are the polygons (contourpy, an independent
    # marching-squares), the holes their rings off the edge, each with its area
    rng = np.random.default_rng(31)
    grid = levelset.Grid.square(0.02, 41)
    coarse = rng.standard_normal((9, 9))
    from scipy.ndimage import zoom

    phi = zoom(coarse, 41 / 9, order=3)[:41, :41] - 0.3
    polys = levelset.polygons(phi, grid)
    isl = features.islands(phi, grid)
    assert isl.count == len(polys) > 3
    outer = sorted(
        abs(levelset.geometry._ring_area(o)) - sum(abs(levelset.geometry._ring_area(h)) for h in hs)
        for o, hs in polys
    )
    np.testing.assert_allclose(sorted(isl.areas), outer, rtol=1e-9, atol=1e-12)
    hs = features.holes(phi, grid)
    rings = [h for _, hh in polys for h in hh]
    assert hs.count == len(rings)
    np.testing.assert_allclose(
        sorted(hs.areas), sorted(abs(levelset.geometry._ring_area(h)) for h in rings), rtol=1e-9
    )


def test_islands_touching_the_frame_or_a_terminal_are_wired():
    inner = _square(3 * MM)  # in the middle: touches nothing
    left = _square(3 * MM, cx=-18 * MM)  # on the left side of the frame
    phi = np.maximum(inner, left)
    isl = features.islands(phi, GRID)
    order = np.argsort([isl.labels[GRID.ny // 2, 0], isl.labels[GRID.ny // 2, GRID.nx // 2]])
    assert isl.count == 2
    assert list(features.wired(phi, isl, _frame(GRID))[order]) == [True, False]
    # the clean-up drops the unwired island and keeps the wired one
    cleaned = features.clean(phi, GRID, terminal=_frame(GRID))
    after = features.islands(cleaned, GRID)
    assert after.count == 1 and after.labels[GRID.ny // 2, 0] == 1
    assert after.areas[0] == pytest.approx(isl.areas[order[0]], rel=1e-3)
    # a terminal on the right side only: none wired; the largest island (the inner one,
    # by a grid cell's round-off) is joined to it by a strip, the other dropped
    right = np.abs(GRID.X - GRID.x[-1])
    assert not features.wired(phi, isl, right).any()
    joined = features.clean(phi, GRID, terminal=right)
    after = features.islands(joined, GRID)
    assert after.count == 1 and features.wired(joined, after, right).all()
    assert after.labels[GRID.ny // 2, GRID.nx // 2] == 1 and after.labels[GRID.ny // 2, 8] == 0


def test_an_unwired_design_is_joined_to_its_nearest_terminal_around_a_keep_out_zone():
    # an island left of a keep-out wall (x in [4, 6] mm, y above -12 mm), the terminal
    # the right side: the strip runs below the wall, the shortest path through the
    # membrane, and is at least the minimum feature wide (open/close leaves it)
    wall = np.minimum(1 * MM - np.abs(GRID.X - 5 * MM), GRID.Y + 12 * MM)
    grid = levelset.Grid(GRID.x, GRID.y, excluded=(-wall - 0.5 * MM,))
    phi = grid.confine(_square(4 * MM, cx=-8 * MM))
    right = np.abs(GRID.X - GRID.x[-1])
    r = 0.5 * MM
    cleaned = features.clean(phi, grid, radius=r, terminal=right)
    isl = features.islands(cleaned, grid)
    assert isl.count == 1 and features.wired(cleaned, isl, right).all()
    on = cleaned > 0
    assert not np.any(on & (wall > -0.5 * MM))  # clear of the wall by the zone's margin
    assert np.any(on[:, np.argmin(np.abs(GRID.x - 5 * MM))])  # it passes the wall, below
    # the strip: 2 (r + h) wide along the shortest path, from the square's corner
    # (-4, -4) mm around the wall's foot (5 - 1.5, -13.5) mm, then to the frame
    h = grid.h
    down = np.hypot(8.5 * MM - 1.5 * MM, 9.5 * MM) + 3 * MM + 15 * MM
    strip = levelset.exact_area(cleaned, grid) - levelset.exact_area(phi, grid)
    assert strip == pytest.approx(2 * (r + h) * down, rel=0.15)
    assert features.narrow_area(cleaned, grid, r) < 0.02 * strip
    # a terminal no path reaches (a wall across the membrane): reported, not erased
    closed = levelset.Grid(GRID.x, GRID.y, excluded=(np.abs(GRID.X - 5 * MM) - 1 * MM,))
    held = features.clean(closed.confine(phi), closed, radius=r, terminal=right)
    assert features.islands(held, closed).count == 1
    assert not features.wired(held, features.islands(held, closed), right).any()


def test_a_part_cut_off_at_a_neck_is_rejoined_not_dropped():
    # a band wired to the left frame and a disk 2 mm to its right (a neck a step pinched,
    # the gap wider than the closing fills): the clean-up drops the unwired disk and
    # records its area; with ``rejoin`` a strip across the 2 mm joins it back, at least
    # the minimum feature wide
    band = 3 * MM - (GRID.X - GRID.x[0])
    disk = 4 * MM - np.hypot(GRID.X - (GRID.x[0] + 9 * MM), GRID.Y)
    phi = levelset.reinitialize(np.maximum(band, disk), GRID)
    left = GRID.X - GRID.x[0]
    isl = features.islands(phi, GRID)
    assert isl.count == 2 and features.wired(phi, isl, left).tolist() == [True, False]
    r, min_area = 0.5 * MM, 1 * MM**2
    record: dict = {}
    dropped = features.clean(phi, GRID, r, min_area, left, record=record)
    assert features.islands(dropped, GRID).count == 1
    assert record["unwired_dropped"] == pytest.approx(np.pi * 16 * MM**2, rel=2e-3)
    record = {}
    joined = features.clean(phi, GRID, r, min_area, left, rejoin=True, record=record)
    after = features.islands(joined, GRID)
    assert after.count == 1 and features.wired(joined, after, left).all()
    assert record.get("unwired_dropped", 0.0) == 0.0  # nothing dropped
    strip = levelset.exact_area(joined, GRID) - levelset.exact_area(phi, GRID)
    # the wiring strip's width (more than 2 r) over the 2 mm gap, and a little more where
    # it meets the disk's curve and the closing fills the notches
    width = 2 * features._strip_half(r, GRID)
    assert width > 2 * r and width * 2 * MM < strip < width * 4 * MM
    assert features.narrow_area(joined, GRID, r) < 0.02 * strip


def test_clean_removes_small_islands_and_fills_small_holes():
    big = _square(10 * MM)
    speck = 0.5 * MM - np.hypot(GRID.X - 15 * MM, GRID.Y - 15 * MM)  # 0.79 mm^2
    pinhole = 0.4 * MM - np.hypot(GRID.X, GRID.Y)  # 0.5 mm^2
    phi = np.minimum(np.maximum(big, speck), -pinhole)
    assert features.islands(phi, GRID).count == 2 and features.holes(phi, GRID).count == 1
    cleaned = features.clean(phi, GRID, min_area=1 * MM**2)
    assert features.islands(cleaned, GRID).count == 1
    assert features.holes(cleaned, GRID).count == 0
    assert levelset.exact_area(cleaned, GRID) == pytest.approx(400 * MM**2, rel=2e-3)
    # below the minimum area nothing changes
    assert features.holes(features.clean(phi, GRID, min_area=0.1 * MM**2), GRID).count == 1


def test_the_minimum_feature_and_area_are_mapped_to_the_reference_configuration():
    held = {"design.min_feature_mm": 1.0, "design.min_area_mm2": 10.0}
    cfg = config.load("case1", overrides={**held, "design.min_feature_mm": 1.5})
    assert cfg.feature_radius == pytest.approx(0.25e-3)  # 1.5 mm / 3 / 2
    assert cfg.reference_min_area == pytest.approx(10e-6 / 9)
    ref = config.load("case1", overrides={**held, "design.feature_configuration": "reference"})
    assert ref.feature_radius == pytest.approx(0.5e-3)
    assert ref.reference_min_area == pytest.approx(10e-6)
    # the mask's check reads the same limits in the mask's configuration (prestretch 3 x 3)
    assert cfg.feature_limits("prestretched") == (cfg.min_feature, cfg.min_area)  # as given
    assert cfg.feature_limits("reference") == pytest.approx((0.5e-3, 10e-6 / 9))
    assert ref.feature_limits("prestretched") == pytest.approx((3e-3, 90e-6))


def test_the_defaults_hold_1_mm_10_mm2_and_the_wiring_and_all_three_can_be_set_off():
    from dea_fenicsx.optim.features import FeatureFilter

    cfg = config.load("case1")
    assert (cfg.min_feature, cfg.min_area) == pytest.approx((1e-3, 10e-6)) and cfg.wiring
    assert cfg.feature_configuration == "prestretched"
    assert FeatureFilter(cfg, cases.membrane_grid(cfg)).active
    off = {"design.min_feature_mm": 0.0, "design.min_area_mm2": 0.0, "design.wiring": False}
    free = config.load("case1", overrides=off)
    assert not FeatureFilter(free, cases.membrane_grid(free)).active


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        ({"design.min_feature_mm": -1.0}, "design.min_feature_mm"),
        ({"design.min_area_mm2": -1.0}, "design.min_area_mm2"),
        ({"design.min_feature_mm": 120.0}, "design.min_feature_mm"),  # 40 mm x 3
        ({"design.feature_continuation": 200.0}, "design.feature_continuation"),
        (  # 130 mm across on a membrane 120 mm wide (prestretched)
            {"design.feature_continuation": 13.0, "design.min_feature_mm": 10.0},
            "design.feature_continuation",
        ),
        (
            {"design.feature_continuation": 2.0, "design.min_feature_mm": 0.0},
            "design.feature_continuation",
        ),
        (
            {"design.wiring": True, "design.terminals": [{"box_mm": [-5, -5, 5, 5]}]},
            "design.terminals",
        ),
        ({"design.wiring": True, "design.terminals": [{"side": "middle"}]}, "design.terminals"),
        ({"design.wiring": True, "design.terminals": [{"corner": 1}]}, "design.terminals"),
        (
            {"design.terminals": [{"side": "left"}], "design.wiring": False},
            "design.terminals",
        ),
    ],
)
def test_bad_feature_keys_are_refused_naming_the_key(overrides, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        config.load("case1", overrides=overrides)


def test_a_terminal_on_a_free_side_is_refused(tmp_path, capsys):
    from dea_fenicsx.app.cli import main

    toml = tmp_path / "strip.toml"
    toml.write_text(
        'name = "strip"\n[membrane]\nshape = "rectangle"\nwidth_mm = 40\nheight_mm = 20\n'
        'clamped = ["top", "bottom"]\n[[targets]]\npoint_mm = [0, 0]\ndirection = [1, 0]\n'
        '[design]\nwiring = true\n[[design.terminals]]\nside = "left"\n'
    )
    assert main(["solve", str(toml), "--json"]) == 2
    assert "design.terminals" in capsys.readouterr().err
    # a zone over the top edge's left half: the terminal is that part of the frame
    ok = config.load(toml, overrides={"design.terminals": [{"box_mm": [-25, 5, 0, 15]}]})
    grid = cases.membrane_grid(ok)
    d = cases.terminal_distance(ok, grid)
    row = np.argmin(np.abs(grid.y - 10e-3))  # the top edge
    assert d[row, np.argmin(np.abs(grid.x + 10e-3))] < 1e-9
    assert d[row, np.argmin(np.abs(grid.x - 5e-3))] == pytest.approx(5e-3, abs=grid.h)


def _small(**overrides) -> config.Config:
    base = {
        "mesh.n": 16,
        "levelset.grid": 41,
        "design.min_feature_mm": 1.0,
        "design.min_area_mm2": 40.0,
        "design.wiring": True,
    }
    return config.load("case1", overrides={**base, **overrides})


@pytest.mark.mpi
def test_every_accepted_design_is_clean_and_two_ranks_agree():
    from dea_fenicsx.optim import Optimizer
    from dea_fenicsx.optim.analysis import Problem
    from dea_fenicsx.optim.features import FeatureFilter

    histories = []
    for comm in (MPI.COMM_WORLD, MPI.COMM_SELF):
        problem = Problem.build(_small(), comm)
        filt = FeatureFilter(problem.cfg, problem.grid)
        seen = []

        def check(row, phi, filt=filt, seen=seen):
            seen.append(filt.record(phi))

        result = Optimizer(problem).run(max_iter=12, callback=check)
        histories.append([h["objective_mm"] for h in result.history])
        for rec in seen[1:]:  # the first is the initial design, before any step
            assert rec["unwired_islands"] == 0
            assert rec["islands"] == 0 or rec["smallest_island_mm2"] >= 40.0
            assert rec["holes"] == 0 or rec["smallest_hole_mm2"] >= 40.0
    assert histories[0][-1] > histories[0][0]
    # the initial design moves nothing (J ~ 1e-8 mm): an absolute tolerance there
    np.testing.assert_allclose(histories[0], histories[1], rtol=1e-8, atol=1e-10)


@pytest.mark.mpi
def test_a_step_that_cuts_a_part_off_is_retried_with_the_part_joined_back():
    """generated5 (``bench --quality``): from iteration 15 its steps pinch a 26-32 mm^2
    part off at a neck; dropped as unwired, it failed the acceptance at any step size and
    the run stalled at iteration 24 ("step below tolerance"). The retry at the same step
    with the part joined back is accepted, and the run goes on; two ranks as one."""
    from dea_fenicsx.optim import Optimizer
    from dea_fenicsx.optim.analysis import Problem
    from dea_fenicsx.optim.features import FeatureFilter
    from dea_fenicsx.optim.quality import generated_case

    histories = []
    for comm in (MPI.COMM_WORLD, MPI.COMM_SELF):
        problem = Problem.build(generated_case(5), comm)
        opt = Optimizer(problem)
        filt = FeatureFilter(problem.cfg, problem.grid)
        rejoined, records = [], []

        def seen(row, phi, opt=opt, filt=filt, rejoined=rejoined, records=records):
            rejoined.append(opt.loop.rejoin)  # this accepted trial was a rejoining retry
            records.append(filt.record(phi))

        result = opt.run(max_iter=40, callback=seen)
        assert result.reason == "maximum iterations" and len(result.history) == 40
        assert any(rejoined)
        assert all(rec["unwired_islands"] == 0 for rec in records[1:])
        assert result.history[-1]["objective_mm"] > result.history[24]["objective_mm"]
        histories.append([h["objective_mm"] for h in result.history])
    np.testing.assert_allclose(histories[0], histories[1], rtol=1e-8)


def test_the_length_scale_continuation_runs_a_coarse_phase_first():
    from dea_fenicsx.optim import Optimizer
    from dea_fenicsx.optim.analysis import Problem

    cfg = _small(**{"design.feature_continuation": 4.0, "optimization.min_iter": 3})
    cfg = config.replace(cfg, optimization={**cfg.optimization, "stop_window": 3, "rel_tol": 0.05})
    opt = Optimizer(Problem.build(cfg))
    r = cfg.feature_radius
    assert opt.phases.radii == pytest.approx([4 * r, r])
    assert opt.phases.phases == [(False, cfg.smoothing)] * 2
    radii = []
    opt.run(max_iter=40, callback=lambda row, phi: radii.append(opt.trials.features.radius))
    # the coarse phase first, then the minimum feature itself to the end
    assert radii[0] == pytest.approx(4 * r) and radii[-1] == pytest.approx(r)
    assert radii == sorted(radii, reverse=True)


def test_the_circles_edge_wires_and_the_record_counts_unwired_islands_with_the_wiring_off():
    from dea_fenicsx.optim.features import FeatureFilter

    cfg = config.load("circle", overrides={"design.wiring": False})
    grid = cases.membrane_grid(cfg)
    X, Y = grid.X, grid.Y
    edge = 3 * MM - np.hypot(X + 20 * MM, Y)  # a disk over the circle's left edge
    inner = 3 * MM - np.hypot(X - 5 * MM, Y)  # inside: touches nothing
    phi = np.maximum(edge, inner)
    isl = features.islands(phi, grid)
    assert isl.count == 2
    d = cases.terminal_distance(cfg, grid)
    wired = features.wired(phi, isl, d)
    assert sorted(wired) == [False, True]
    rec = FeatureFilter(cfg, grid).record(phi)
    assert not rec["wiring_enforced"] and rec["unwired_islands"] == 1
    # the inner disk, in the prestretched configuration (x 9)
    assert rec["unwired_area_mm2"] == pytest.approx(9 * np.pi * 9, rel=2e-2)


def test_an_island_holding_its_electrodes_keep_in_zone_is_kept_and_still_counted_unwired():
    """The positioner with a pad per electrode off the frame: the clean-up keeps the
    island over an electrode's own pad (the pad's bound would put it back), drops the same
    island for the other electrode, and the record counts it unwired."""
    from dea_fenicsx.optim.features import FeatureFilter

    pads = [
        {"center_mm": [12.0, 12.0], "radius_mm": 2.0, "electrode": "A"},
        {"center_mm": [-14.0, 12.0], "radius_mm": 2.0, "electrode": "B"},
    ]
    small = {"mesh.n": 8, "levelset.grid": 81}
    cfg = config.load("positioner", overrides={**small, "design.keep_in": pads})
    grid = cases.membrane_grid(cfg)
    ff = FeatureFilter(cfg, grid)
    disk = levelset.reinitialize(4 * MM - np.hypot(grid.X - 12 * MM, grid.Y - 12 * MM), grid)
    frame = levelset.reinitialize(-8 * MM - grid.X, grid)  # a strip on the left edge
    phi = np.maximum(disk, frame)
    assert features.islands(phi, grid).count == 2
    area = levelset.exact_area(phi, grid)
    kept = ff.apply(phi, area, 1e-12, electrode=0)  # A: its pad's island stays
    assert kept is phi
    dropped = ff.apply(phi, area, 1e-12, electrode=1)  # B: not its pad, unwired
    assert features.islands(dropped, grid).count == 1
    pad_a = np.hypot(grid.X - 12 * MM, grid.Y - 12 * MM) < 1.5 * MM
    assert np.all(ff.terminal_for(0)[pad_a] == 0.0)
    assert np.all(ff.terminal_for(1)[pad_a] == ff.terminal[pad_a])
    assert np.all(ff.terminal[pad_a] > 5 * MM)  # the pad is off the frame
    assert ff.record(phi)["unwired_islands"] == 1
    plain = config.load("positioner", overrides=small)  # no zones: the terminals alone
    free = FeatureFilter(plain, cases.membrane_grid(plain))
    assert free.terminal_for(0) is free.terminal


def test_clean_removes_a_sliver_and_keeps_the_rest():
    disk = 6 * MM - np.hypot(GRID.X, GRID.Y)
    # a sliver 0.15 mm wide (0.6 spacings: its nodes 0.3 spacings inside) out to 14 mm
    sliver = np.minimum(0.075 * MM - np.abs(GRID.Y), 14 * MM - np.abs(GRID.X))
    phi = levelset.reinitialize(np.maximum(disk, sliver), GRID)
    before = levelset.exact_area(phi, GRID)
    cleaned = features.clean(phi, GRID, radius=0.25 * MM, signed=True)
    after = levelset.exact_area(cleaned, GRID)
    assert before - after > 1.2 * MM**2  # nearly all of the sliver's 1.3 mm^2 (on the grid)
    assert not np.any((cleaned > 0) & (np.abs(GRID.X) > 6.5 * MM))
    # a design without narrow features is left exactly as it is
    assert features.clean(disk, GRID, radius=0.25 * MM) is disk


def test_the_mask_check_wires_at_the_loops_terminals(tmp_path):
    from dea_fenicsx.app import maskcheck

    toml = tmp_path / "strip.toml"
    toml.write_text(
        'name = "strip"\n[membrane]\nshape = "rectangle"\nwidth_mm = 40\nheight_mm = 20\n'
        'clamped = ["top", "bottom"]\n[[targets]]\npoint_mm = [0, 0]\ndirection = [1, 0]\n'
    )
    frame = config.load(toml)
    # the top edge's left half: 20 mm of the frame's 2 x 40 mm (reference)
    wired = {"design.wiring": True, "design.terminals": [{"box_mm": [-25, 5, 0, 15]}]}
    box = config.load(toml, overrides=wired)
    assert maskcheck.terminals(frame, "reference").length == pytest.approx(80.0)
    assert maskcheck.terminals(box, "reference").length == pytest.approx(20.0)
    lx = box.stretches[0]
    assert maskcheck.terminals(box, "prestretched").length == pytest.approx(20.0 * lx)
    assert maskcheck.terminals(box, "prestretched").bounds[3] == pytest.approx(
        10.0 * box.stretches[1]
    )
