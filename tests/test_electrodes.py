"""Several independently driven electrodes (issue 19): config, gap, state, gradients."""

import json
import tomllib
from importlib import resources

import numpy as np
import pytest
from conftest import taylor_rates

from dea_fenicsx import config, levelset
from dea_fenicsx.cases import design_gap, domain_area, intuitive_electrodes, intuitive_levelset
from dea_fenicsx.config import ConfigError
from dea_fenicsx.optim.adjoint import Adjoint
from dea_fenicsx.optim.analysis import Problem, design_grid
from dea_fenicsx.optim.loadcases import LoadCaseSet
from dea_fenicsx.state import margins

TIGHT = {"snes_rtol": 1e-13, "snes_atol": 1e-11, "snes_stol": 0.0, "snes_max_it": 50}


def _raw(case="positioner") -> dict:
    text = resources.files("dea_fenicsx.cases").joinpath(f"{case}.toml").read_text()
    return tomllib.loads(text)


def _small(cfg, n=12, grid=41):
    return config.replace(cfg, mesh_n=n, grid_n=grid, smoothing=1.5e-3, petsc_options=TIGHT)


# -- config ------------------------------------------------------------------------------
def test_positioner_config_in_si():
    cfg = config.load("positioner")
    assert [e.name for e in cfg.electrodes] == ["A", "B"]
    assert [c.voltages for c in cfg.load_cases] == [(6000.0, 0.0), (0.0, 6000.0)]
    assert [c.targets for c in cfg.load_cases] == [(0,), (1,)]
    assert cfg.targets[1].direction == (0.0, 1.0)
    assert cfg.area_fraction == pytest.approx(0.6) and cfg.voltage == 6000.0
    assert cfg.reference_gap == pytest.approx(1e-3 / 3)


def _bad(edit) -> str:
    raw = _raw()
    edit(raw)
    with pytest.raises(ConfigError) as err:
        config.from_dict(raw)
    return str(err.value)


@pytest.mark.parametrize(
    "edit, key, words",
    [
        (
            lambda r: r["load_cases"][0]["voltages_kV"].update(C=1.0),
            "load_cases[0].voltages_kV",
            "must name electrodes",
        ),
        (
            lambda r: r["load_cases"][1]["voltages_kV"].update(B=-1.0),
            "load_cases[1].voltages_kV",
            "'B': must lie in [0, 100]",
        ),
        (lambda r: r["electrodes"][1].update(name="A"), "electrodes[1].name", "unique"),
        (
            lambda r: r["electrodes"][0].update(area_fracton=0.2),
            "electrodes[0].area_fracton",
            "did you mean 'area_fraction'",
        ),
        (
            lambda r: r["electrodes"][0].pop("area_fraction"),
            "electrodes[0].area_fraction",
            "is required",
        ),
        (lambda r: r["electrodes"][0].update(area_fraction=0.8), "electrodes", "sum to less"),
        (lambda r: r["load_cases"][0].pop("targets"), "load_cases[0].targets", "non-empty"),
        (
            lambda r: r["load_cases"][0]["targets"][0].update(point_mm=[30, 0]),
            "load_cases[0].targets[0].point_mm",
            "inside the membrane",
        ),
        (
            lambda r: r.update(targets=[{"point_mm": [0, 0], "direction": [1, 0]}]),
            "targets",
            "must not be given with [[load_cases]]",
        ),
        (
            lambda r: r.setdefault("optimization", {}).update(area_fraction=0.3),
            "optimization.area_fraction",
            "per electrode",
        ),
        (
            lambda r: r.setdefault("breakdown", {}).update(constraint=True),
            "breakdown.constraint",
            "not supported",
        ),
        (
            lambda r: r.setdefault("optimization", {}).update(initial="circles"),
            "optimization.initial",
            "another initial design is not supported",
        ),
        (
            lambda r: r.setdefault("optimization", {}).update(holes_x=4),
            "optimization.holes_x",
            "not supported",
        ),
        (lambda r: r.pop("electrodes"), "load_cases", "must come with [[electrodes]]"),
    ],
)
def test_bad_electrode_tables_are_rejected_with_the_key(edit, key, words):
    msg = _bad(edit)
    assert f"'{key}'" in msg and words in msg, msg


def test_bad_electrode_table_exits_2(tmp_path):
    import subprocess
    import sys

    text = resources.files("dea_fenicsx.cases").joinpath("positioner.toml").read_text()
    path = tmp_path / "bad.toml"
    path.write_text(text.replace("B = 0.0", "BB = 0.0"))
    out = subprocess.run(
        [sys.executable, "-m", "dea_fenicsx", "solve", str(path)], capture_output=True, text=True
    )
    assert out.returncode == 2, out.stderr
    assert "load_cases[0].voltages_kV" in out.stderr and "did you mean 'B'" in out.stderr


# -- gap ---------------------------------------------------------------------------------
def test_intuitive_electrodes_hold_their_area_and_the_gap():
    cfg = config.load("positioner")
    grid = design_grid(cfg)
    phis = intuitive_electrodes(cfg, grid)
    for e, phi in zip(cfg.electrodes, phis, strict=True):
        assert levelset.exact_area(phi, grid) / cfg.side**2 == pytest.approx(e.area_fraction, 1e-5)
    assert levelset.min_gap(phis) >= design_gap(cfg, grid) * (1 - 1e-9) > cfg.reference_gap
    # the crossing strips are split along the diagonal: the corner node below it is B's
    i, j = grid.shape[0] // 20, grid.shape[1] // 10  # y small, x a little larger
    assert phis[1][i, j] > 0 > phis[0][i, j]


def test_intuitive_electrodes_step_over_a_jump_of_their_area(tmp_path):
    """A CAD outline (LINEs and ARCs) with a circular hole and a glued disk, necked by its
    free sides to a gap stretch of 0.44: B's area jumps by 1.7e-4 of the membrane between
    two adjacent offsets (-1.8965 mm, where its contour meets the disk's hold; no jump
    without the disk), over its 0.2 (0.19993 -> 0.20010). The bisection ran its 200
    halvings on the two floats and refused the design ('no intuitive design of area 0.2',
    a traceback from optimize); the nearer side of the jump is the design."""
    import ezdxf

    doc = ezdxf.new("R2010")
    msp, layer = doc.modelspace(), {"layer": "FRAME"}
    msp.add_line((-30, -15), (-30, 15), dxfattribs=layer)
    msp.add_line((-30, 15), (25, 15), dxfattribs=layer)
    msp.add_arc((25, 10), 5, 0, 90, dxfattribs=layer)
    msp.add_line((30, 10), (30, -10), dxfattribs=layer)
    msp.add_arc((25, -10), 5, 270, 360, dxfattribs=layer)
    msp.add_line((25, -15), (-30, -15), dxfattribs=layer)
    msp.add_circle((-12, 0), 4, dxfattribs=layer)
    doc.saveas(tmp_path / "outline.dxf")
    box = [[-31.0, 14.9, 25.1, 15.1], [-31.0, -15.1, 25.1, -14.9]]
    cfg = config.from_dict(
        {
            "name": "lab",
            "membrane": {
                "shape": "polygon",
                "dxf": str(tmp_path / "outline.dxf"),
                "prestretch": [1.5, 2.5],
                "clamped": [{"box_mm": b} for b in box],
            },
            "bodies": [{"name": "puck", "center_mm": [12.0, 0.0], "radius_mm": 4.0}],
            "design": {"min_gap_mm": 1.5},
            "electrodes": [
                {"name": "A", "area_fraction": 0.25, "point_mm": [-5.0, 0.0], "normal": [1, 0]},
                {"name": "B", "area_fraction": 0.2, "point_mm": [0.0, -5.0], "normal": [0, 1]},
            ],
            "targets": [{"body": "puck", "direction": [1.0, 0.0]}],
        }
    )
    grid = design_grid(cfg)
    phis = intuitive_electrodes(cfg, grid, stretch=0.44)
    free = domain_area(cfg, grid)
    for k, (e, phi) in enumerate(zip(cfg.electrodes, phis, strict=True)):
        area = levelset.exact_area(grid.hold(phi, k), grid) / free
        assert area == pytest.approx(e.area_fraction, rel=1e-3), e.name


def test_separation_keeps_signed_distances_apart_by_the_gap():
    grid = levelset.Grid.square(0.02, 161)
    rng = np.random.default_rng(3)
    centres = rng.uniform(-0.01, 0.01, (3, 2))
    phis = [0.012 - np.hypot(grid.X - cx, grid.Y - cy) for cx, cy in centres]
    gap = 1e-3
    out = levelset.separate(phis, gap)
    assert levelset.min_gap(out) >= gap * (1 - 1e-12)
    # geometric gap between the marching-squares contours
    rings = [np.vstack(levelset.contours(p, grid)) for p in out]
    for a in range(3):
        for b in range(a + 1, 3):
            d = np.min(np.hypot(*(rings[a][:, None, :] - rings[b][None, :, :]).T))
            assert d >= 0.99 * gap, (a, b, d)
    kept = levelset.exclude(phis[0], out[1:], gap)
    assert np.all(kept <= phis[0]) and levelset.min_gap([kept, *out[1:]]) >= gap * (1 - 1e-12)


# -- state and gradients -----------------------------------------------------------------
def _one_electrode(load_case: bool = True):
    """Case I written with one [[electrodes]] table (and one load case)."""
    raw = _raw("case1")
    d = raw.pop("design")
    area = raw["optimization"].pop("area_fraction")
    raw["electrodes"] = [{"name": "E", "area_fraction": area, **d, "voltage_kV": 6.0}]
    if load_case:
        raw["load_cases"] = [
            {"name": "c", "voltages_kV": {"E": 6.0}, "targets": raw.pop("targets")}
        ]
    return config.from_dict(raw)


@pytest.mark.parametrize("load_case", [True, False])
def test_one_electrode_is_the_single_electrode_configuration(load_case):
    one = _one_electrode(load_case)
    assert one.electrodes == () and one.load_cases == ()
    assert one == config.load("case1")


def test_one_electrode_optimises_as_the_single_electrode_path(tmp_path):
    from dea_fenicsx.app.cli import main

    text = resources.files("dea_fenicsx.cases").joinpath("case1.toml").read_text()
    path = tmp_path / "one.toml"
    path.write_text(
        text.replace("[design]", '[[electrodes]]\nname = "E"\narea_fraction = 0.45')
        .replace("[optimization]\narea_fraction = 0.45\n", "")
        .replace(
            "[[targets]]",
            '[[load_cases]]\nname = "c"\nvoltages_kV = { E = 6.0 }\n[[load_cases.targets]]',
        )
    )
    assert config.load(str(path)) == _one_electrode()
    args = ["--max-iter", "6", "--no-verify", "--no-report", "-q", "--mesh", "12"]
    assert main(["optimize", str(path), "--out", str(tmp_path / "a"), *args]) == 0
    assert main(["optimize", "case1", "--out", str(tmp_path / "b"), *args]) == 0
    rows = [
        [",".join(r.split(",")[:-1]) for r in (tmp_path / d / "history.csv").read_text().split()]
        for d in ("a", "b")
    ]
    assert rows[0] == rows[1]  # every column but the wall time


def test_one_electrode_in_the_state_is_the_single_path():
    """Two load cases of one electrode (the several-electrode path): each case's objective
    and gradient are the single path's, bit for bit."""
    raw = _raw("case1")
    d = raw.pop("design")
    area = raw["optimization"].pop("area_fraction")
    targets = raw.pop("targets")
    raw["loading"].pop("voltage_kV")  # the load cases give it
    raw["electrodes"] = [{"name": "E", "area_fraction": area, **d}]
    raw["load_cases"] = [
        {"name": "six", "voltages_kV": {"E": 6.0}, "targets": targets},
        {"name": "five", "voltages_kV": {"E": 5.0}, "targets": targets, "weight": 0.0},
    ]
    multi = _small(config.from_dict(raw))
    single = _small(config.load("case1"))
    p1, p2 = Problem.build(single), Problem.build(multi)
    phi = intuitive_levelset(single, p1.grid.X, p1.grid.Y) - 1e-3 * p1.grid.Y / 0.02
    p1.solve(phi)
    g1 = Adjoint(p1.state).grid_gradient(p1.transfer)
    at_six = margins.evaluate(p1.state)
    cases = LoadCaseSet(p2, Adjoint(p2.state))
    _, J2, (g2,) = cases.solve([phi])
    assert J2 == p1.state.objective()
    np.testing.assert_array_equal(g2, g1)
    p1.solve(phi, voltage=5e3)
    assert cases.objectives[1] == pytest.approx(p1.state.objective(), rel=1e-9)
    # each load case's margins are those of its own state (the single path's)
    records = cases.records()
    for record, own in zip(records, (at_six, margins.evaluate(p1.state)), strict=True):
        for key in ("breakdown_ratio_max", "min_principal_stress_kPa"):
            assert record[key] == pytest.approx(own[key], rel=1e-9), (record["name"], key)
    assert records[1]["breakdown_ratio_max"] < 0.9 * records[0]["breakdown_ratio_max"]
    assert -cases.case_displacements(1).sum() == cases.objectives[1]  # the last state left


@pytest.mark.mpi
@pytest.mark.parametrize("electrode", [0, 1])
def test_taylor_gradient_per_electrode(electrode):
    cfg = _small(config.load("positioner"))
    problem = Problem.build(cfg)
    grid = problem.grid
    phis = intuitive_electrodes(cfg, grid)
    # off every symmetry of the case
    phis = [p - 1e-3 * (grid.X + 0.3 * grid.Y) / 0.02 for p in phis]
    cases = LoadCaseSet(problem, Adjoint(problem.state))

    def J(p):
        trial = list(phis)
        trial[electrode] = p
        return cases.solve(trial, gradient=False)[1]

    _, J0, grads = cases.solve(phis)
    assert all(np.abs(g).max() > 0 for g in grads)
    rng = np.random.default_rng(7 + electrode)
    X, Y = grid.X / 0.04, grid.Y / 0.04
    dphi = 1e-3 * (1 + X + 0.5 * Y + 0.3 * rng.uniform(-1, 1, grid.shape))
    rate0, rate1 = taylor_rates(
        J, grads[electrode], phis[electrode], dphi, [0.04, 0.02, 0.01, 0.005]
    )
    assert np.all(rate0 > 0.8) and np.all(rate0 < 1.2), rate0
    assert np.all(rate1 > 1.9), rate1


def test_each_load_case_moves_the_centre_its_way():
    cfg = _small(config.load("positioner"))
    problem = Problem.build(cfg)
    cases = LoadCaseSet(problem, Adjoint(problem.state))
    cases.solve(intuitive_electrodes(cfg, problem.grid), gradient=False)
    (x,), (y,) = cases.displacements
    assert x > 1e-3 and y > 1e-3  # mm-scale motion along +x, then +y
    assert x == pytest.approx(y, rel=1e-2)  # the case is symmetric about the diagonal
    records = cases.records()
    assert records[0]["voltages_kV"] == {"A": 6.0, "B": 0.0}
    assert records[1]["objective_mm"] == pytest.approx(y * 1e3)
    # mirror images: the same margins, the smallest stress at the mirrored point
    a, b = records
    assert 0.1 < a["breakdown_ratio_max"] == pytest.approx(b["breakdown_ratio_max"], rel=1e-6)
    assert a["min_principal_stress_kPa"] == pytest.approx(b["min_principal_stress_kPa"], rel=1e-6)
    np.testing.assert_allclose(
        a["min_principal_stress_at_mm"][::-1], b["min_principal_stress_at_mm"]
    )


def test_outside_disk_electrodes_may_centre_on_the_frame_but_not_cover_the_membrane():
    raw = _raw()
    raw["electrodes"][1].update(intuitive="outside-disk", point_mm=[20.0, 20.0], radius_mm=30.0)
    cfg = config.from_dict(raw)
    assert cfg.electrodes[1].intuitive.point == (0.02, 0.02)
    raw["electrodes"][1]["radius_mm"] = 60.0
    with pytest.raises(ConfigError, match=r"'electrodes\[1\].radius_mm' = 60.0: must be below"):
        config.from_dict(raw)


def test_several_electrodes_take_the_one_run_path(tmp_path, monkeypatch):
    """``optimize_case`` runs several electrodes too, with the single electrode's handling:
    a signal ends the run with its design, history and a ``result.json`` that says
    "interrupted" and names the electrodes' targets."""
    import os
    import signal

    from dea_fenicsx.app import interrupt
    from dea_fenicsx.app.electrodes import LEVELSETS
    from dea_fenicsx.app.run import optimize_case
    from dea_fenicsx.optim.objective import LoadCaseObjective

    solve, calls = LoadCaseObjective.solve, {"n": 0}

    def solve_then_signal(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            os.kill(os.getpid(), signal.SIGINT)
        return solve(self, *args, **kwargs)

    monkeypatch.setattr(LoadCaseObjective, "solve", solve_then_signal)
    cfg = _small(config.load("positioner"), n=8)
    out = tmp_path / "run"
    with pytest.raises(interrupt.Interrupted) as info:
        optimize_case(cfg, out, max_iter=10, quiet=True, verify=False, pictures=False)
    assert info.value.status == 130 and LEVELSETS in str(info.value)
    result = json.loads((out / "result.json").read_text())
    assert result["reason"] == "interrupted" and 0 < result["iterations"] < 10
    assert result["area_fraction_targets"] == {e.name: e.area_fraction for e in cfg.electrodes}
    assert (out / LEVELSETS).is_file() and (out / "history.csv").is_file()
