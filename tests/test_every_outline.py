"""Everything that exists works on every outline, or is refused naming its key: on a
small circle (clamped all round) and a small rectangle with free edges (clamped top and
bottom, [1, 3]), a few iterations of both area modes, several electrodes and load cases,
the robust and the constrained objectives, and the commands ``optimize`` (with
``--resume``), ``report`` and ``sweep voltage``; the initial designs hold f on them."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dea_fenicsx import cases, config, levelset
from dea_fenicsx.app import report
from dea_fenicsx.app.cli import main
from dea_fenicsx.optim import Optimizer, area_ok
from dea_fenicsx.optim.analysis import Problem
from dea_fenicsx.optim.history import initial_design

SMALL = """
[mesh]
n = 16
[levelset]
grid = 41
smoothing_mm = 1.5
"""
CIRCLE = """
[membrane]
shape = "circle"
radius_mm = 20.0
prestretch = 3.0
"""
STRIP = """
[membrane]
shape = "rectangle"
width_mm = 40.0
height_mm = 20.0
clamped = ["top", "bottom"]
prestretch = [1.0, 3.0]
"""
ONE = """
[[targets]]
point_mm = [{x}, 0.0]
direction = [1.0, 0.0]
[design]
intuitive = "half-plane"
point_mm = [0.0, 0.0]
normal = [-1.0, 0.0]
[optimization]
area_fraction = 0.45
{extra}
"""
SEVERAL = """
[[electrodes]]
name = "A"
area_fraction = 0.25
point_mm = [-6.0, 0.0]
[[electrodes]]
name = "B"
area_fraction = 0.25
point_mm = [6.0, 0.0]
normal = [-1.0, 0.0]
[[load_cases]]
name = "a"
voltages_kV = {{A = 6.0}}
[[load_cases.targets]]
point_mm = [{x}, 0.0]
direction = [-1.0, 0.0]
[[load_cases]]
name = "b"
voltages_kV = {{B = 6.0}}
[[load_cases.targets]]
point_mm = [{x}, 0.0]
direction = [1.0, 0.0]
"""
# the target: off-centre in the circle, on the strip's right free edge
OUTLINES = {"circle": (CIRCLE, 8.0), "strip": (STRIP, 19.9)}


def _text(outline: str, several: bool = False, extra: str = "") -> str:
    membrane, x = OUTLINES[outline]
    body = SEVERAL.format(x=x) if several else ONE.format(x=x, extra=extra)
    return f'name = "{outline}"\n' + membrane + SMALL + body


def _config(tmp_path, outline: str, several: bool = False, extra: str = "") -> config.Config:
    path = tmp_path / f"{outline}.toml"
    path.write_text(_text(outline, several, extra))
    return config.load(path)


def _run(cfg: config.Config, iterations: int):
    problem = Problem.build(cfg)
    return problem, Optimizer(problem).run(max_iter=iterations)


@pytest.mark.parametrize("outline", OUTLINES)
@pytest.mark.parametrize("initial", ["holes", "circles"])
def test_the_initial_designs_hold_f_on_the_outline(tmp_path, outline, initial):
    """The holes (or disks) radius is found for the membrane's own area (it was set for
    the bounding square: 0.445 of the circle for f = 0.45)."""
    cfg = _config(tmp_path, outline, extra=f'initial = "{initial}"')
    grid = cases.membrane_grid(cfg)
    phi = initial_design(cfg, grid)
    assert cases.area_fraction(cfg, grid, phi) == pytest.approx(0.45, rel=1e-6)


@pytest.mark.parametrize("outline", OUTLINES)
@pytest.mark.parametrize("mode", ["equal", "at-most"])
def test_both_area_modes(tmp_path, outline, mode):
    cfg = _config(tmp_path, outline, extra=f'area_constraint = "{mode}"')
    _, result = _run(cfg, 4)
    h = result.history
    assert len(h) == 4 and h[-1]["objective_mm"] > h[0]["objective_mm"]
    assert area_ok(h[-1]["area_fraction"], cfg)


@pytest.mark.parametrize("outline", OUTLINES)
@pytest.mark.parametrize(
    "extra",
    ["voltages_kV = [5.0, 6.0]", "[breakdown]\nconstraint = true", "[tension]\nconstraint = true"],
    ids=["robust", "breakdown", "tension"],
)
def test_robust_and_constrained_objectives(tmp_path, outline, extra):
    cfg = _config(tmp_path, outline, extra=extra)
    _, result = _run(cfg, 3)
    h = result.history
    assert len(h) == 3 and np.isfinite(h[-1]["objective_mm"])
    assert area_ok(h[-1]["area_fraction"], cfg)


@pytest.mark.parametrize("outline", OUTLINES)
def test_several_electrodes_and_load_cases(tmp_path, outline):
    cfg = _config(tmp_path, outline, several=True)
    problem = Problem.build(cfg)
    optimizer = Optimizer(problem)
    result = optimizer.run(max_iter=3)
    h = result.history
    assert len(h) == 3 and np.isfinite(h[-1]["objective_mm"])
    for e in ("A", "B"):
        assert h[-1][f"area_{e}"] == pytest.approx(0.25, rel=0.005)
    phis = list(result.phi)
    gap = cases.design_gap(cfg, problem.grid, problem.gap_stretch())
    assert levelset.min_gap(phis) >= gap * (1 - 1e-9)
    # the record's gap in the prestretched configuration holds min_gap_mm
    info, _, _ = optimizer.objective.solve(phis, gradient=False)
    record = optimizer.objective.record(result.phi, "optimized", info, 0.0)
    assert record["min_gap_mm"] >= cfg.min_gap * 1e3


@pytest.mark.parametrize("outline", OUTLINES)
def test_optimize_resume_report_and_sweep(tmp_path, outline):
    path = tmp_path / f"{outline}.toml"
    path.write_text(_text(outline))
    out = tmp_path / "run"
    common = ["--out", str(out), "-q", "--no-verify", "--no-report"]
    assert main(["optimize", str(path), "--max-iter", "2", *common]) == 0
    first = (out / "history.csv").read_text().splitlines()
    assert main(["optimize", str(path), "--max-iter", "4", "--resume", *common]) == 0
    result = json.loads((out / "result.json").read_text())
    assert result["iterations"] == 4
    # the run folder's own config (not the built-in case of the same name)
    assert report.read_config(out).mesh_n == 16
    # continued, not restarted: the first run's rows kept as they were
    assert (out / "history.csv").read_text().splitlines()[: len(first)] == first
    assert main(["report", str(out), "--only", "pattern", "deformed", "fields", "-q"]) == 0
    assert (out / "pattern.png").is_file() and (out / "deformed.png").is_file()
    assert main(["sweep", "voltage", str(out), "--to", "6", "--steps", "3", "-q"]) == 0
    assert any(out.glob("sweep_voltage*"))


def test_the_full_intuitive_electrode_covers_an_off_centre_membrane():
    """``design.intuitive = "full"`` on a polygon off the origin: the whole membrane (it
    was the square of side ``cfg.side`` about the origin, which misses most of it)."""
    raw = {
        "name": "offset",
        "membrane": {"shape": "polygon", "outline_mm": [[10, 20], [50, 20], [30, 45]]},
        "targets": [{"point_mm": [30.0, 30.0], "direction": [1.0, 0.0]}],
        "design": {"intuitive": "full", "point_mm": [30.0, 30.0]},
    }
    cfg = config.from_dict(raw)
    grid = cases.membrane_grid(cfg)
    phi = cases.intuitive_levelset(cfg, grid.X, grid.Y)
    assert cases.area_fraction(cfg, grid, phi) == pytest.approx(1.0, rel=1e-6)
