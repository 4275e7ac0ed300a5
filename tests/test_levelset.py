"""Tests of dea_fenicsx.levelset: HJ evolution, reinitialisation, areas, designs, files."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from scipy import ndimage

from dea_fenicsx import levelset as ls
from dea_fenicsx.levelset import bench, geometry, hj

H0 = 0.02  # half width of D (m)


@pytest.fixture(scope="module")
def grid() -> ls.Grid:
    return ls.Grid.square(H0, 81)


def crossing_shift(a: np.ndarray, b: np.ndarray) -> float:
    """Largest move (in grid spacings) of the zero crossings along grid edges from a to b."""
    worst = 0.0
    for axis in (0, 1):
        a0, b0 = np.moveaxis(a, axis, 0), np.moveaxis(b, axis, 0)
        ca = (a0[1:] > 0) != (a0[:-1] > 0)
        cb = (b0[1:] > 0) != (b0[:-1] > 0)
        assert np.array_equal(ca, cb), "the set of cut edges changed"
        ta = a0[:-1][ca] / (a0[:-1][ca] - a0[1:][ca])
        tb = b0[:-1][ca] / (b0[:-1][ca] - b0[1:][ca])
        worst = max(worst, float(np.max(np.abs(ta - tb))))
    return worst


def components(mask: np.ndarray) -> int:
    return int(ndimage.label(mask)[1])


# ----------------------------------------------------------------------------- grid


def test_grid_defaults_and_validation(grid):
    assert grid.shape == (81, 81)
    assert grid.dx == pytest.approx(0.0005) and grid.dy == pytest.approx(0.0005)
    assert grid.X.shape == grid.Y.shape == (81, 81)
    assert np.all(np.diff(grid.X, axis=1) > 0) and np.all(np.diff(grid.Y, axis=0) > 0)
    assert grid.total_area == pytest.approx(0.04**2)
    assert grid.cell_area == pytest.approx(0.0005**2)
    assert grid.weights.sum() == pytest.approx(grid.total_area, rel=1e-12)
    g2 = ls.Grid.over(0.0, 1.0, -1.0, 1.0, 11, 5)
    assert g2.shape == (5, 11) and g2.dx == pytest.approx(0.1) and g2.dy == pytest.approx(0.5)
    assert g2 == ls.Grid.over(0.0, 1.0, -1.0, 1.0, 11, 5) and g2 != grid
    with pytest.raises(ValueError, match="strictly increasing"):
        ls.Grid(np.array([0.0, 2.0, 1.0]), np.array([0.0, 1.0]))
    with pytest.raises(ValueError, match="uniformly"):
        ls.Grid(np.array([0.0, 1.0, 3.0]), np.array([0.0, 1.0]))
    with pytest.raises(ValueError, match="shape"):
        ls.smoothed_area(np.zeros((80, 81)), grid, 1e-3)


# ----------------------------------------------------------------------------- HJ


def test_sign_convention_positive_speed_grows_electrode(grid):
    phi = ls.circles(grid, [(0.001, -0.002)], 0.007)
    a0 = ls.exact_area(phi, grid)
    grown = ls.evolve(phi, 1.0, grid, steps=4)
    shrunk = ls.evolve(phi, -1.0, grid, steps=4)
    assert ls.exact_area(grown, grid) > a0 * 1.05
    assert ls.exact_area(shrunk, grid) < a0 * 0.95
    # d(phi)/dt = +|grad phi| V_n: a signed distance rises by V_n t everywhere it is smooth
    plane = ls.half_plane(grid, (0.0, 0.0), (1.0, 0.0))  # electrode on x < 0
    t = 4 * ls.cfl_time_step(0.5, grid)
    moved = ls.evolve(plane, 0.5, grid, steps=4)
    np.testing.assert_allclose(moved, plane + 0.5 * t, atol=1e-12)
    # ... so the boundary x = 0 moves to x = +0.5 t (outward from the electrode)
    i = np.argmin(np.abs(moved[40]))
    assert grid.x[i] + moved[40, i] == pytest.approx(0.5 * t, abs=1e-12)


def test_expanding_circle_first_order_or_better():
    r0, t_end, c = 0.004, 0.006, (0.0007, -0.0003)
    hs, errs = [], []
    for n in (41, 81, 161):
        g = ls.Grid.square(H0, n)
        phi = ls.circles(g, [c], r0)
        steps = int(np.ceil(t_end / ls.cfl_time_step(1.0, g)))
        out = ls.evolve(phi, np.ones(g.shape), g, steps=steps, dt=t_end / steps)
        radius = np.sqrt(ls.exact_area(out, g) / np.pi)
        hs.append(g.h)
        errs.append(abs(radius - (r0 + t_end)))
    orders = np.diff(np.log(errs)) / np.diff(np.log(hs))
    fit = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    print(f"expanding circle: errors {errs} m, pairwise orders {orders}, fitted order {fit:.2f}")
    assert errs[-1] < 0.02 * hs[-1]
    assert np.all(orders >= 1.0) and fit >= 1.0


@pytest.mark.parametrize("shape, tol", [("disk", 0.01), ("zalesak", 0.05)])
def test_rigid_rotation_keeps_area(shape, tol):
    """A full revolution under V_n = u . n of the rigid rotation u = (-y, x).

    Tolerances (81 x 81, 0.5 mm, no reinitialisation): 1 % for a 6 mm disk, 5 % for
    Zalesak's slotted disk (2 mm slot = 4 spacings, its sharp corners are smeared).
    """
    g = ls.Grid.square(H0, 81)
    c, r = (0.0, 0.008), 0.006
    phi = ls.circles(g, [c], r)
    if shape == "zalesak":
        w, y0, y1 = 0.002, c[1] - r - 0.001, c[1] + 0.003
        slot = ls.from_polygons(
            g, [np.array([[-w / 2, y0], [w / 2, y0], [w / 2, y1], [-w / 2, y1]])]
        )
        phi = ls.intersection(phi, ls.complement(slot))
    a0 = ls.exact_area(phi, g)
    ux, uy = -g.Y, g.X
    dt0 = 0.5 * g.h / 0.0145  # CFL 0.5 for the speed at the shape (|u| <= 14.5 mm/s)
    steps = int(np.ceil(2 * np.pi / dt0))
    out = phi
    for _ in range(steps):
        out = ls.hj_step(out, ls.normal_speed(out, g, ux, uy), g, 2 * np.pi / steps)
    change = ls.exact_area(out, g) / a0 - 1.0
    mismatch = np.count_nonzero((out > 0) != (phi > 0)) * g.cell_area / a0
    print(f"{shape}: area change {change:+.4f}, mismatch {mismatch:.3f} after a revolution")
    assert abs(change) < tol
    assert mismatch < (0.06 if shape == "disk" else 0.35)


def test_speed_callable_is_evaluated_at_every_stage(grid):
    phi = ls.circles(grid, [(0.0, 0.0)], 0.006)
    vn = np.sin(grid.X / 0.005)
    dt = ls.cfl_time_step(vn, grid)
    calls = []

    def speed(p):
        calls.append(p.copy())
        return vn

    for rk in (1, 2, 3):
        calls.clear()
        np.testing.assert_array_equal(
            ls.hj_step(phi, speed, grid, dt, rk=rk), ls.hj_step(phi, vn, grid, dt, rk=rk)
        )
        assert len(calls) == rk
    np.testing.assert_array_equal(calls[0], phi)


def test_cfl_and_evolve_edge_cases(grid):
    vn = np.zeros(grid.shape)
    vn[3, 4] = -2.0
    assert ls.cfl_time_step(vn, grid, 0.4) == pytest.approx(0.4 * grid.h / 2.0)
    assert ls.cfl_time_step(0.0, grid) == np.inf
    phi = ls.circles(grid, [(0.0, 0.0)], 0.005)
    np.testing.assert_array_equal(ls.evolve(phi, 0.0, grid, steps=3), phi)
    with pytest.raises(ValueError):
        ls.evolve(phi, np.full(grid.shape, np.nan), grid)
    with pytest.raises(ValueError):
        ls.hj_step(phi, 1.0, grid, dt=-1.0)
    # RK orders agree to within a small fraction of the spacing on a smooth problem
    a = ls.evolve(phi, 1.0, grid, steps=4, rk=2)
    b = ls.evolve(phi, 1.0, grid, steps=4, rk=3)
    assert np.max(np.abs(a - b)[np.abs(phi) < 0.004]) < 0.05 * grid.h


def test_blocked_and_single_pass_updates_agree(monkeypatch):
    g = ls.Grid.over(-0.02, 0.02, -0.015, 0.015, 97, 73)  # non-square
    rng = np.random.default_rng(3)
    phi = ls.holes(g, 3, 2, 0.003) + 1e-4 * rng.standard_normal(g.shape)
    vn = np.sin(g.X / 0.004) * np.cos(g.Y / 0.005)
    dt = ls.cfl_time_step(vn, g)
    a = ls.hj_step(phi, vn, g, dt)
    monkeypatch.setattr(hj, "_BLOCK_NODES", 600)  # forces blocks of 4 rows
    b = ls.hj_step(phi, vn, g, dt)
    np.testing.assert_array_equal(a, b)
    # and an anisotropic grid goes through the general path
    g3 = ls.Grid.over(-0.02, 0.02, -0.02, 0.02, 81, 41)
    p3 = ls.circles(g3, [(0.0, 0.0)], 0.008)
    out = ls.evolve(p3, 1.0, g3, steps=4)
    t = 4 * ls.cfl_time_step(1.0, g3)
    r = np.sqrt(ls.exact_area(out, g3) / np.pi)
    assert r == pytest.approx(0.008 + t, abs=0.05 * g3.h)


# ----------------------------------------------------------------------------- topology


def test_two_disks_merge_under_positive_speed(grid):
    phi = ls.circles(grid, [(-0.0055, 0.0), (0.0055, 0.0)], 0.004)  # 3 mm apart
    assert components(phi > 0) == 2
    steps = int(np.ceil(0.002 / ls.cfl_time_step(1.0, grid)))
    out = ls.evolve(phi, 1.0, grid, steps=steps)
    assert components(out > 0) == 1
    assert components(out <= 0) == 1


def test_holes_merge_and_vanish(grid):
    phi = ls.holes(grid, 2, 1, 0.008)  # two holes of 8 mm at x = -+10 mm, 4 mm apart
    assert components(phi <= 0) == 2
    steps = int(np.ceil(0.003 / ls.cfl_time_step(1.0, grid)))
    merged = ls.evolve(phi, -1.0, grid, steps=steps)  # negative speed: holes grow
    assert components(merged <= 0) == 1
    gone = ls.evolve(ls.holes(grid, 3, 3, 0.002), 1.0, grid, steps=2 * steps)  # holes close
    assert components(gone <= 0) == 0 and np.all(gone > 0)


# ----------------------------------------------------------------------------- reinit


def test_reinitialize_restores_distance_and_keeps_contour(grid):
    c, r = (0.0011, -0.0007), 0.0093
    exact = ls.circles(grid, [c], r)
    rad = np.hypot(grid.X - c[0], grid.Y - c[1])
    away = rad > 3 * grid.h  # the centre of the disk is the only kink
    away[:2] = away[-2:] = False
    away[:, :2] = away[:, -2:] = False
    ellipse = 1.0 - (grid.X - c[0]) ** 2 / 0.012**2 - (grid.Y - c[1]) ** 2 / 0.007**2
    distorted = {
        "scaled": 3.0 * exact,
        "wavy": exact * (1.0 + 0.3 * np.sin(grid.X / 0.005)),
        "quadratic": exact + 20.0 * exact**2,
    }
    for name, phi in {**distorted, "ellipse": ellipse}.items():
        d = ls.reinitialize(phi, grid)
        shift = crossing_shift(phi, d)
        print(f"reinit {name}: contour moved by {shift:.3f} spacings at most")
        assert shift < 0.1
        assert np.array_equal(d > 0, phi > 0)
        if name in distorted:
            gy, gx = np.gradient(d, grid.dy, grid.dx)
            dev = np.abs(np.hypot(gx, gy) - 1.0)[away]
            print(f"reinit {name}: max ||grad phi| - 1| = {dev.max():.3f} away from the centre")
            assert dev.max() < 0.05
            assert np.max(np.abs(d - exact)) < 0.5 * grid.h
    # repeated reinitialisation hardly drifts (scikit-fmm's own seeds shrink the disk)
    d = exact.copy()
    for _ in range(20):
        d = ls.reinitialize(d, grid)
    assert ls.exact_area(d, grid) == pytest.approx(ls.exact_area(exact, grid), rel=1e-3)
    assert crossing_shift(exact, d) < 0.1
    # narrow band: the same near the contour, clamped beyond
    band = 4 * grid.h
    db = ls.reinitialize(exact * 3.0, grid, band=band)
    near = np.abs(exact) < 3 * grid.h
    np.testing.assert_allclose(db[near], ls.reinitialize(exact * 3.0, grid)[near], atol=1e-12)
    assert np.max(np.abs(db)) <= band + 1e-15
    for seed in ("contour", "linear"):
        ds = ls.reinitialize(exact * 3.0, grid, seed=seed)
        assert crossing_shift(exact, ds) < 0.1
        assert np.max(np.abs(ds - exact)) < 0.5 * grid.h


def test_reinitialize_without_contour(grid):
    full = ls.reinitialize(np.ones(grid.shape), grid)
    empty = ls.reinitialize(-np.ones(grid.shape), grid)
    assert np.all(full > 0) and np.all(empty < 0)
    assert ls.exact_area(full, grid) == pytest.approx(grid.total_area)


# ----------------------------------------------------------------------------- areas


def test_exact_area_circle_and_square(grid):
    r = 0.0093
    a = ls.exact_area(ls.circles(grid, [(0.0011, -0.0007)], r), grid)
    assert a == pytest.approx(np.pi * r**2, rel=0.005)
    sq = np.array([[-0.0071, -0.0052], [0.0083, -0.0052], [0.0083, 0.0061], [-0.0071, 0.0061]])
    a = ls.exact_area(ls.from_polygons(grid, [sq]), grid)
    assert a == pytest.approx(0.0154 * 0.0113, rel=0.005)
    assert ls.exact_area(np.ones(grid.shape), grid) == pytest.approx(grid.total_area)
    assert ls.exact_area(-np.ones(grid.shape), grid) == 0.0


def test_exact_area_matches_contours_and_saddles(grid):
    rng = np.random.default_rng(0)
    phi = ndimage.gaussian_filter(rng.standard_normal(grid.shape), 2.0)  # many saddles
    rings = ls.contours(phi, grid)
    assert all(np.array_equal(r[0], r[-1]) for r in rings)
    assert sum(geometry._ring_area(r) for r in rings) == pytest.approx(
        ls.exact_area(phi, grid), rel=1e-9
    )
    # a 2 x 2 saddle: both resolutions of the ambiguity
    g = ls.Grid.over(0.0, 1.0, 0.0, 1.0, 2, 2)
    t = 1.0 / 3.0  # crossings at 1/3 from the positive corners (values 1, -2)
    connected = np.array([[1.0, -2.0], [-2.0, 1.0]]) + 0.6  # centre value > 0
    assert ls.exact_area(np.array([[1.0, -2.0], [-2.0, 1.0]]), g) == pytest.approx(t * t)
    c = connected
    tt = c[0, 0] / (c[0, 0] - c[0, 1])  # all four crossings at the same fraction
    assert ls.exact_area(c, g) == pytest.approx(1.0 - (1.0 - tt) ** 2)


def test_cut_cell_areas_every_sign_pattern_against_contour_polygons():
    """Each cut cell's area (Green's theorem on the crossings) against the area of the
    polygons contourpy traces in that one cell, for all 14 sign patterns of the corners
    with random magnitudes, saddles read both ways."""
    rng = np.random.default_rng(3)
    g = ls.Grid.over(0.0, 1.0, 0.0, 1.0, 2, 2)
    readings = {True: 0, False: 0}  # saddles read as two corners, as one region
    for pattern in range(1, 15):
        signs = np.array([1.0 if pattern >> k & 1 else -1.0 for k in range(4)])
        for _ in range(20):
            corners = signs * rng.uniform(0.05, 2.0, 4)  # counter-clockwise from (0, 0)
            phi = np.array([[corners[0], corners[1]], [corners[3], corners[2]]])
            _, _, a, _, separate, corner = geometry.cut_cell_areas(phi)
            expected = sum(geometry._ring_area(r) for r in ls.contours(phi, g))
            assert a[0] == pytest.approx(expected, rel=1e-12, abs=1e-15)
            if separate[0]:
                assert corner[0].sum() == pytest.approx(a[0], rel=1e-14)
            if pattern in (5, 10):  # corners 0 and 2, or 1 and 3, inside: a saddle
                readings[bool(separate[0])] += 1
    assert readings[True] > 0 and readings[False] > 0, readings


def test_contours_close_along_domain_boundary(grid):
    phi = ls.half_plane(grid, (0.0031, 0.0), (1.0, 0.0))  # electrode touches three sides
    rings = ls.contours(phi, grid)
    assert len(rings) == 1
    ring = rings[0]
    assert np.array_equal(ring[0], ring[-1])
    assert geometry._ring_area(ring) == pytest.approx(0.04 * 0.0231, rel=1e-9)  # CCW outer
    assert ring[:, 0].min() == pytest.approx(-H0) and ring[:, 0].max() == pytest.approx(0.0031)
    holey = ls.holes(grid, 2, 2, 0.003)
    polys = ls.polygons(holey, grid)
    assert len(polys) == 1 and len(polys[0][1]) == 4
    assert all(geometry._ring_area(h) < 0 for h in polys[0][1])
    assert ls.contours(-np.ones(grid.shape), grid) == []


def test_smoothed_area_converges_to_exact_area():
    g = ls.Grid.square(H0, 161)
    phi = ls.circles(g, [(0.0011, -0.0007)], 0.0093)
    exact = ls.exact_area(phi, g)
    errs = [abs(ls.smoothed_area(phi, g, k * g.h) - exact) / exact for k in (8, 4, 2, 1)]
    print("smoothed area relative errors (eps = 8, 4, 2, 1 h):", errs)
    assert all(b < a for a, b in zip(errs, errs[1:], strict=False))
    assert errs[-1] < 1e-3


def test_heaviside_properties():
    eps = 0.3
    p = np.linspace(-1, 1, 2001)
    hv, dh = ls.heaviside(p, eps), ls.heaviside_derivative(p, eps)
    assert hv[0] == 0.0 and hv[-1] == 1.0 and ls.heaviside(0.0, eps) == pytest.approx(0.5)
    assert np.all(np.diff(hv) >= -1e-15)
    np.testing.assert_allclose(np.gradient(hv, p), dh, atol=2e-3)  # H' is H's derivative
    assert np.sum(0.5 * (dh[1:] + dh[:-1]) * np.diff(p)) == pytest.approx(1.0, rel=1e-5)
    assert ls.heaviside_derivative(eps, eps) == 0.0  # continuous derivative at +-eps
    with pytest.raises(ValueError):
        ls.heaviside(p, 0.0)


def test_taylor_smoothed_area_gradient(grid):
    eps = 1.5 * grid.h
    phi = ls.holes(grid, 4, 4, 0.003)
    rng = np.random.default_rng(42)
    dphi = grid.h * (rng.random(grid.shape) - 0.3)  # asymmetric perturbation
    a0 = ls.smoothed_area(phi, grid, eps)
    g = ls.smoothed_area_gradient(phi, grid, eps)
    assert g.shape == phi.shape
    slope = float(np.sum(g * dphi))
    taus = 0.5 ** np.arange(2, 8)
    r0, r1 = [], []
    for tau in taus:
        a = ls.smoothed_area(phi + tau * dphi, grid, eps)
        r0.append(abs(a - a0))
        r1.append(abs(a - a0 - tau * slope))
    rate0 = np.diff(np.log(r0)) / np.diff(np.log(taus))
    rate1 = np.diff(np.log(r1)) / np.diff(np.log(taus))
    print("Taylor rates without gradient:", rate0, "with gradient:", rate1)
    assert np.all(np.abs(rate0 - 1.0) < 0.1)
    assert np.all(rate1 > 1.8)


# ----------------------------------------------------------------------------- velocity


def test_extend_velocity_constant_along_normals(grid):
    c, r = (0.0011, -0.0007), 0.009
    phi = ls.circles(grid, [c], r)
    theta = np.arctan2(grid.Y - c[1], grid.X - c[0])
    target = np.cos(theta) + 0.5 * np.sin(2 * theta)  # constant along the normals (rays)
    rng = np.random.default_rng(1)
    noisy = target + 5.0 * (np.abs(phi) > 2 * grid.h) * rng.standard_normal(grid.shape)
    rad = np.hypot(grid.X - c[0], grid.Y - c[1])
    away = rad > 4 * grid.h
    fmm = ls.extend_velocity(noisy, phi, grid)
    assert np.max(np.abs(fmm - target)[away]) < 0.2
    assert np.mean(np.abs(fmm - target)[away]) < 0.02
    near = ls.extend_velocity(noisy, phi, grid, band=1.5 * grid.h, method="nearest")
    assert np.max(np.abs(near - target)[away]) < 0.5  # nearest node, not nearest point
    assert np.mean(np.abs(near - target)[away]) < 0.05
    mask = np.abs(phi) < grid.h
    fm = ls.extend_velocity(noisy, phi, grid, band=mask)
    assert np.max(np.abs(fm - target)[away]) < 0.2
    with pytest.raises(ValueError):
        ls.extend_velocity(noisy, phi, grid, method="magic")
    with pytest.raises(ValueError, match="non-finite"):
        ls.extend_velocity(np.full(grid.shape, np.nan), phi, grid)
    garbage = np.where(np.abs(phi) > 2 * grid.h, np.nan, target)  # NaN off the band is fine
    np.testing.assert_allclose(ls.extend_velocity(garbage, phi, grid), fmm, atol=1e-12)
    full = np.ones(grid.shape)  # no contour: nothing to extend
    np.testing.assert_array_equal(ls.extend_velocity(garbage, full, grid), np.nan_to_num(garbage))


def test_normal_speed_of_rigid_motion(grid):
    phi = ls.circles(grid, [(0.0, 0.0)], 0.008)
    vn = ls.normal_speed(phi, grid, 2.0, 0.0)
    theta = np.arctan2(grid.Y, grid.X)
    ring = np.abs(phi) < 2 * grid.h
    assert np.max(np.abs(vn - 2.0 * np.cos(theta))[ring]) < 0.05


# ----------------------------------------------------------------------------- designs


def test_circles_and_holes(grid):
    r = 0.0015
    phi = ls.holes(grid, 5, 4, r)
    assert components(phi <= 0) == 20 and components(phi > 0) == 1
    hole_area = grid.total_area - ls.exact_area(phi, grid)
    assert hole_area == pytest.approx(20 * np.pi * r**2, rel=0.04)  # r = 3 spacings only
    # exact signed distance between the holes: distance to the nearest hole boundary
    cx = -H0 + 0.5 * 0.04 / 5
    cy = -H0 + 0.5 * 0.04 / 4
    i, j = np.argmin(np.abs(grid.y - cy)), np.argmin(np.abs(grid.x - (cx + 0.004)))
    assert phi[i, j] == pytest.approx(np.hypot(grid.x[j] - cx, grid.y[i] - cy) - r)
    staggered = ls.holes(grid, 5, 4, r, stagger=True)
    assert components(staggered <= 0) == 18
    # overlapping disks: a union that is again a signed distance
    u = ls.circles(grid, [(-0.003, 0.0), (0.003, 0.0)], 0.005)
    assert components(u > 0) == 1
    assert u[40, 40] == pytest.approx(np.sqrt(0.005**2 - 0.003**2), abs=0.3 * grid.h)


def test_from_polygons_even_odd(grid):
    outer = np.array([[-0.01, -0.01], [0.01, -0.01], [0.01, 0.01], [-0.01, 0.01]])
    inner = 0.5 * outer[::-1]
    tri = np.array([[0.012, 0.012], [0.018, 0.012], [0.012, 0.018], [0.012, 0.012]])
    phi = ls.from_polygons(grid, [outer, inner, tri])
    area = 0.02**2 - 0.01**2 + 0.5 * 0.006**2
    assert ls.exact_area(phi, grid) == pytest.approx(area, rel=0.005)
    assert phi[40, 40] == pytest.approx(-0.005)  # centre of the hole: 5 mm to its edge
    assert phi[40, 40 + 15] == pytest.approx(0.0025)  # between hole and outer edge
    assert components(phi > 0) == 2
    with pytest.raises(ValueError):
        ls.from_polygons(grid, [np.zeros((2, 2))])


def test_from_image(tmp_path, grid):
    iio = pytest.importorskip("imageio.v3")
    n = 400
    u = (np.arange(n) + 0.5) / n * 0.04 - H0
    U, V = np.meshgrid(u, u[::-1])  # image row 0 is the top (y = +20 mm)
    img = np.full((n, n), 255, dtype=np.uint8)
    img[np.hypot(U - 0.004, V - 0.006) < 0.007] = 0  # black disk, r = 7 mm at (4, 6) mm
    img[(np.abs(U + 0.0123) < 0.004) & (np.abs(V + 0.0101) < 0.003)] = 0  # black rectangle
    img[(np.abs(U - 0.012) < 0.003) & (np.abs(V + 0.012) < 0.003)] = 200  # light grey: bare
    path = tmp_path / "design.png"
    iio.imwrite(path, img)
    phi = ls.from_image(grid, path)
    assert ls.exact_area(phi, grid) == pytest.approx(np.pi * 0.007**2 + 0.008 * 0.006, rel=0.01)
    assert phi[np.argmin(np.abs(grid.y - 0.006)), np.argmin(np.abs(grid.x - 0.004))] > 0
    assert components(phi > 0) == 2
    rgba = np.dstack([np.stack([img] * 3, -1), np.full((n, n), 255, np.uint8)])
    iio.imwrite(tmp_path / "rgba.png", rgba)
    rgba_phi = ls.from_image(grid, tmp_path / "rgba.png")
    assert ls.exact_area(rgba_phi, grid) == pytest.approx(ls.exact_area(phi, grid), rel=1e-6)
    with pytest.raises(FileNotFoundError):
        ls.from_image(grid, tmp_path / "missing.png")


def test_half_plane_and_set_operations(grid):
    p = ls.half_plane(grid, (0.005, 0.005), (np.cos(np.pi / 6), np.sin(np.pi / 6)))
    assert p[np.argmin(np.abs(grid.y - 0.005)), np.argmin(np.abs(grid.x - 0.005))] == pytest.approx(
        0.0, abs=1e-15
    )
    gy, gx = np.gradient(p, grid.dy, grid.dx)
    np.testing.assert_allclose(np.hypot(gx, gy), 1.0)
    a = ls.circles(grid, [(0.0, 0.0)], 0.005)
    b = ls.circles(grid, [(0.004, 0.0)], 0.005)
    assert ls.exact_area(ls.union(a, b), grid) > ls.exact_area(a, grid)
    assert ls.exact_area(ls.intersection(a, b), grid) < ls.exact_area(a, grid)
    assert ls.exact_area(ls.complement(a), grid) == pytest.approx(
        grid.total_area - ls.exact_area(a, grid), rel=1e-9
    )


def test_resample(grid):
    lin = 3.0 * grid.X - 2.0 * grid.Y + 0.01
    fine = ls.Grid.over(-0.025, 0.025, -0.02, 0.02, 121, 57)
    np.testing.assert_allclose(
        ls.resample(grid, lin, fine), 3.0 * fine.X - 2.0 * fine.Y + 0.01, atol=1e-14
    )
    phi = ls.circles(grid, [(0.001, 0.0)], 0.008)
    back = ls.resample(
        ls.Grid.square(H0, 161), ls.resample(grid, phi, ls.Grid.square(H0, 161)), grid
    )
    np.testing.assert_allclose(back, phi, atol=1e-15)


# ----------------------------------------------------------------------------- files


def test_npz_round_trip(tmp_path, grid):
    phi = ls.holes(grid, 3, 3, 0.002)
    path = tmp_path / "sub" / "levelset.npz"
    ls.save_npz(path, grid, phi)
    assert sorted(os.listdir(path.parent)) == ["levelset.npz"]  # no temporary left behind
    g2, p2 = ls.load_npz(path)
    assert g2 == grid
    np.testing.assert_array_equal(p2, phi)
    with np.load(path) as data:
        assert sorted(data.files) == ["phi", "x", "y"]
        assert data["phi"].shape == (81, 81)
    ls.save_npz(path, grid, -phi)  # overwrite in place
    np.testing.assert_array_equal(ls.load_npz(path)[1], -phi)
    with pytest.raises(ValueError):
        ls.save_npz(path, grid, np.full(grid.shape, np.nan))


def _write(path, **arrays):
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    return path


@pytest.mark.parametrize(
    "case, match",
    [
        ("missing", "does not exist"),
        ("garbage", "cannot be read"),
        ("npy", "single .npy"),
        ("nokey", "missing key"),
        ("shape", "shape"),
        ("nan", "non-finite"),
        ("decreasing", "strictly increasing"),
        ("nonuniform", "uniformly"),
        ("short", "at least 2"),
        ("complex", "real numbers"),
    ],
)
def test_npz_bad_files(tmp_path, case, match):
    x = np.linspace(-H0, H0, 5)
    y = np.linspace(-H0, H0, 4)
    phi = np.zeros((4, 5))
    path = tmp_path / f"{case}.npz"
    if case == "garbage":
        path.write_bytes(b"this is not a zip file")
    elif case == "npy":
        with open(path, "wb") as fh:
            np.save(fh, phi)
    elif case == "nokey":
        _write(path, x=x, phi=phi)
    elif case == "shape":
        _write(path, x=x, y=y, phi=phi.T)
    elif case == "nan":
        phi[1, 2] = np.nan
        _write(path, x=x, y=y, phi=phi)
    elif case == "decreasing":
        _write(path, x=x[::-1], y=y, phi=phi)
    elif case == "nonuniform":
        _write(path, x=x**3, y=y, phi=phi)
    elif case == "short":
        _write(path, x=x, y=y[:1], phi=phi[:1])
    elif case == "complex":
        _write(path, x=x, y=y, phi=phi + 1j)
    with pytest.raises(ls.LevelSetFileError, match=match) as info:
        ls.load_npz(path)
    assert str(path) in str(info.value)
    assert isinstance(info.value, ValueError)


# ----------------------------------------------------------------------------- benchmark


def test_benchmark_is_json(capsys):
    res = ls.benchmark(n=41, substeps=2, repeats=2)
    text = json.dumps(res)
    assert res["grid"] == [41, 41] and res["substeps"] == 2
    assert 0.0 < res["min_s"] <= res["median_s"]
    assert "reinit_median_s" in text
    bench.main(["--n", "21", "--repeats", "1", "--band", "4"])
    out = json.loads(capsys.readouterr().out)
    assert out["grid"] == [21, 21] and out["band_m"] == pytest.approx(4 * 0.002)


def _neumann_laplacian(n: int, h: float):
    import scipy.sparse as sp

    lap = sp.diags([np.ones(n - 1), -2 * np.ones(n), np.ones(n - 1)], [-1, 0, 1]).tolil()
    lap[0, 1] = lap[n - 1, n - 2] = 2.0  # mirrored ghost node: zero normal derivative
    return lap.tocsr() / h**2


def test_regularize_solves_the_neumann_helmholtz_problem():
    import scipy.sparse as sp

    g = ls.Grid.over(-H0, H0, -0.7 * H0, 0.7 * H0, 13, 9)  # dx != dy, odd and even sizes
    v = np.random.default_rng(3).standard_normal(g.shape) + 0.4
    length = 2.5e-3
    w = ls.regularize(v, g, length)
    ny, nx = g.shape
    lap = sp.kron(sp.eye(ny), _neumann_laplacian(nx, g.dx))
    lap = lap + sp.kron(_neumann_laplacian(ny, g.dy), sp.eye(nx))
    residual = (sp.eye(nx * ny) - length**2 * lap) @ w.ravel() - v.ravel()
    assert np.abs(residual).max() < 1e-12
    # a smoother field, the same weighted mean (Neumann), the identity at length 0
    assert np.abs(np.diff(w, axis=1)).max() < np.abs(np.diff(v, axis=1)).max()
    mean = lambda a: np.sum(g.weights * a) / np.sum(g.weights)  # noqa: E731
    assert mean(w) == pytest.approx(mean(v), rel=1e-12)
    np.testing.assert_array_equal(ls.regularize(v, g, 0.0), v)
    with pytest.raises(ValueError, match="length"):
        ls.regularize(v, g, -1.0)


def test_shift_to_area_restores_the_area_after_a_reinitialisation(grid):
    # an off-centre ellipse, not a signed distance: its reinitialisation shifts the contour
    phi = 1.0 - ((grid.X - 0.003) / 0.011) ** 2 - ((grid.Y + 0.002) / 0.007) ** 2
    area = ls.exact_area(phi, grid)
    again = ls.reinitialize(phi, grid)
    assert ls.exact_area(again, grid) != pytest.approx(area, rel=1e-6)
    tol = 1e-9 * area
    held = ls.shift_to_area(again, grid, area, tol)
    assert abs(ls.exact_area(held, grid) - area) <= tol
    # a constant shift of a fraction of a grid spacing: the distance property is kept
    shift = np.unique(np.round(held - again, 15))
    assert shift.size == 1 and 0 < abs(shift[0]) < grid.dx
    # 1 % more area: the contour grows by about dA / perimeter; 10 % is beyond one grid
    # spacing (not a reinitialisation's correction) and leaves phi unchanged
    grown = ls.shift_to_area(again, grid, 1.01 * area, tol)
    assert ls.exact_area(grown, grid) == pytest.approx(1.01 * area, abs=tol)
    assert np.array_equal(ls.shift_to_area(again, grid, 1.1 * area, tol), again)
    assert ls.shift_to_area(np.full(grid.shape, -1.0), grid, area, tol).max() == -1.0


def test_illinois_finds_the_root_in_its_bracket():
    from dea_fenicsx.base.roots import illinois

    calls = []

    def f(x):
        calls.append(x)
        return x**3 - 2.0

    x = illinois(f, 0.0, -2.0, 4.0, 62.0, 1e-12)
    assert abs(x**3 - 2.0) <= 1e-12 and len(calls) < 40
    assert illinois(f, 0.0, -2.0, 1.0, 1e-13, 1e-12) == 1.0  # an end within tol
