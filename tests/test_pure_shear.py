r"""The built-in ``pure-shear`` case and the homogeneous pure shear in the middle of its strip.

A strip clamped along its long edges (top and bottom) cannot contract along them: far from
its free short edges the state does not depend on X, so the clamps hold ``lambda_x`` (the
frame's) and equilibrium ``d s_y / dY = 0`` makes ``lambda_y`` uniform (the frame's); only
the thickness stretch is free, from plane stress ``s_3 = dW/d lambda_3 = 0``. That is pure
shear, with the closed form (``axisymmetric.Model``: the energy written again in the
principal stretches)

.. math:: s_3(\lambda_x, \lambda_y, \lambda_3; E) = 0, \qquad
          s_{x,y} = \partial W / \partial \lambda_{x,y},

one root in ``lambda_3`` for each voltage (``E = Phi / H``), found here by bisection on the
complex-step derivative of the energy, not from the code's stresses. The test strip is the
case's section widened to 8 times its height, so that its middle is in pure shear to 1e-4.
"""

from __future__ import annotations

import numpy as np
import pytest
from axisymmetric import Model
from mpi4py import MPI
from scipy.optimize import brentq

from dea_fenicsx import config
from dea_fenicsx.optim.analysis import Problem

H = 2e-3  # half the span of the central differences of the stretches (m)


def _closed_form(model: Model, lx: float, ly: float, field: float) -> tuple[float, ...]:
    """(lambda_3, s_x, s_y) of homogeneous pure shear, fully electroded at ``field``."""

    def s3(l3):
        h = 1e-30
        return float(np.imag(model.energy(lx, ly, l3 + 1j * h, field, 1.0)) / h)

    # the stable root: above 0.3 / (lx ly) (the field makes s_3 > 0 again as l3 -> 0)
    l3 = brentq(s3, 0.3 / (lx * ly), 10.0, xtol=1e-15, rtol=4 * np.finfo(float).eps)
    sx, sy, _ = model.stresses(lx, ly, l3, field, 1.0)
    return l3, float(sx), float(sy)


def _strip(comm, voltage_kV: float, width_mm: float = 160.0):
    """The pure-shear case's strip ``width_mm`` wide, fully electroded at ``voltage_kV``:
    the middle's stretches (central differences), thickness stretch and nominal stresses."""
    from dolfinx import fem

    from dea_fenicsx import forms
    from dea_fenicsx.app.post import point_values

    overrides = {
        "membrane.width_mm": width_mm,
        "mesh.n": int(width_mm / 2),
        "levelset.grid": 41,
        "levelset.smoothing_mm": 2.0,
        "optimization.holes_x": 8,  # initial holes this coarse grid resolves (not used)
        "optimization.holes_y": 8,
        "loading.voltage_kV": voltage_kV,
        "loading.prestretch_steps": 4,
        "targets": [{"point_mm": [width_mm / 2 - 0.1, 0.0], "direction": [1.0, 0.0]}],
        "solver": {"petsc": {"snes_rtol": 1e-11}},
    }
    cfg = config.load("pure-shear", overrides=overrides)
    problem = Problem.build(cfg, comm)
    problem.solve(np.ones(problem.grid.shape))
    st = problem.state
    u, lam3 = st.split()
    X = np.array([[H, 0.0], [-H, 0.0], [0.0, H], [0.0, -H], [0.0, 0.0]])
    x = X + point_values(u, X)[:, :2]
    lx, ly = (x[0, 0] - x[1, 0]) / (2 * H), (x[2, 1] - x[3, 1]) / (2 * H)
    P = forms.nominal_stress(st.F, cfg.material, cfg.constants, cfg.permittivity, st.E, st.chi)
    V0 = fem.FunctionSpace(st.mesh, ("DG", 0))
    s = []
    for i in (0, 1):
        f = fem.Function(V0)
        f.interpolate(fem.Expression(P[i, i], V0.element.interpolation_points()))
        s.append(float(point_values(f, X[4:])[0, 0]))
    return cfg, (lx, ly, float(point_values(lam3, X[4:])[0, 0]), *s)


def _model(cfg) -> Model:
    c = cfg.constants
    return Model(mu=c["mu"], kappa=c["kappa"], permittivity=cfg.permittivity)


def test_the_case_is_a_strip_clamped_on_its_long_edges():
    cfg = config.load("pure-shear")
    m = cfg.membrane
    x0, y0, x1, y1 = m.bounds
    assert (x1 - x0, y1 - y0) == pytest.approx((0.12, 0.02))
    assert m.clamped == ("bottom", "top") and m.prestretch == (1.0, 3.0)
    (t,) = cfg.targets
    assert t.point[0] == pytest.approx(x1 - 1e-4) and t.direction == (1.0, 0.0)
    assert cfg.intuitive.point == pytest.approx((0.042, 0.0)) and cfg.intuitive.normal == (-1, 0)
    assert cfg.area_fraction == 0.15


@pytest.mark.mpi
@pytest.mark.parametrize("voltage_kV", [0.0, 6.0])
def test_the_middle_of_the_strip_is_in_homogeneous_pure_shear(voltage_kV):
    """Prestretched (0 kV) and fully electroded at 6 kV: the middle's stretches, thickness
    stretch and nominal stresses against the closed form (measured at 160 mm: stretches
    and lambda_3 within 4e-5, stresses 5e-5 mu; the free edges' influence at 120 mm 5e-4,
    at 60 mm 3 %, where this test fails)."""
    cfg, (lx, ly, l3, sx, sy) = _strip(MPI.COMM_WORLD, voltage_kV)
    ref = _closed_form(_model(cfg), *cfg.stretches, voltage_kV * 1e3 / cfg.thickness)
    np.testing.assert_allclose([lx, ly], cfg.stretches, rtol=1e-4)
    assert l3 == pytest.approx(ref[0], rel=1e-4)
    scale = cfg.constants["mu"]
    np.testing.assert_allclose([sx, sy], ref[1:], rtol=0, atol=2e-4 * scale)


def _small() -> config.Config:
    cfg = config.load("pure-shear")
    return config.replace(cfg, mesh_n=40, grid_n=81, smoothing=1.5e-3)


@pytest.mark.mpi
def test_a_few_iterations_improve_the_pure_shear_strip_and_hold_its_area():
    from dea_fenicsx import cases
    from dea_fenicsx.optim import Optimizer, area_ok

    histories = []
    for comm in (MPI.COMM_WORLD, MPI.COMM_SELF):
        problem = Problem.build(_small(), comm)
        result = Optimizer(problem).run(max_iter=6)
        histories.append(
            np.array([[h["objective_mm"], h["area_fraction"]] for h in result.history])
        )
        assert cases.area_fraction(problem.cfg, problem.grid, result.phi) == pytest.approx(
            result.history[-1]["area_fraction"], rel=1e-12
        )
    h = histories[0]
    # the holes start covers 0.24 of the strip (the largest holes that do not touch leave
    # more than f = 0.15), the area is f from the second iteration; its first step cuts
    # the electrode off both clamps (8 islands, J 0.535 mm, when an unwired design was
    # kept), joined to a clamp now it is one wired island at 0.816 mm and J grows from there
    assert len(h) == 6 and h[-1, 0] > h[1, 0] > 2 * h[0, 0] > 0
    assert area_ok(h[-1, 1], problem.cfg)
    np.testing.assert_allclose(histories[0], histories[1], rtol=1e-8)


def test_optimize_runs_on_the_pure_shear_case(tmp_path):
    import json

    from dea_fenicsx.app import report
    from dea_fenicsx.app.cli import main

    out = tmp_path / "run"
    args = ["--mesh", "40", "--grid", "81", "--max-iter", "4", "--no-report", "--no-verify"]
    assert main(["optimize", "pure-shear", *args, "--out", str(out), "-q"]) == 0
    result = json.loads((out / "result.json").read_text())
    assert result["intuitive"]["objective_mm"] > 0 and result["objective_mm"] > 0
    assert result["area_fraction"] == pytest.approx(0.15, abs=0.15 * 0.005)
    assert report.read_config(out).membrane == config.load("pure-shear").membrane


@pytest.mark.mpi
def test_an_unwired_start_on_the_strip_is_wired_in_every_accepted_design():
    """The wiring when no island is wired (issue 31): a start touching neither clamp, as
    the optimised strip's electrode ends (a disk at mid-height by the free edge), is joined
    to its nearest clamp in the first trial, and every accepted design stays wired; two
    ranks as one."""
    from dea_fenicsx import levelset
    from dea_fenicsx.optim import Optimizer
    from dea_fenicsx.optim.features import FeatureFilter

    histories = []
    for comm in (MPI.COMM_WORLD, MPI.COMM_SELF):
        problem = Problem.build(_small(), comm)
        grid, filt = problem.grid, FeatureFilter(problem.cfg, problem.grid)
        disk = levelset.reinitialize(7.5e-3 - np.hypot(grid.X - 50e-3, grid.Y), grid)
        assert filt.record(disk)["unwired_islands"] == 1
        seen = []
        result = Optimizer(problem).run(
            phi0=disk, max_iter=3, callback=lambda row, phi, s=seen, f=filt: s.append(f.record(phi))
        )
        assert len(seen) >= 3
        for rec in seen[1:]:  # the first is the start, before any clean-up
            assert rec["islands"] == 1 and rec["unwired_islands"] == 0
            assert rec["narrow_area_mm2"] < 1.0  # the strip at least the minimum feature wide
        histories.append([h["objective_mm"] for h in result.history])
    np.testing.assert_allclose(histories[0], histories[1], rtol=1e-8)
