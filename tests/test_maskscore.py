"""The mask is what gets scored: optimize solves the mask.dxf it writes (read back, meshed
conforming); ``solve --mask`` and ``solve --sharp`` give the same value, serially and under
mpirun -n 2; the mask's polylines carry no grid-scale zig-zag (Case I's design)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import shapely

from dea_fenicsx import config, levelset
from dea_fenicsx.app import mask, maskcheck, polylines
from dea_fenicsx.app.cli import main

DATA = Path(__file__).parent / "data"
SMALL_CASE1 = DATA / "small_case1.toml"
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("maskscore") / "run"
    args = ["optimize", str(SMALL_CASE1), "--max-iter", "4", "--no-report", "-q"]
    assert main([*args, "--out", str(out)]) == 0
    return out


def test_optimize_scores_the_masks_it_writes(run):
    r = json.loads((run / "result.json").read_text())
    for rec, name in ((r, "mask.dxf"), (r["intuitive"], "mask_intuitive.dxf")):
        assert (run / name).is_file() and rec["conforming"]["mask"] == name
        assert rec["objective_sharp_mm"] == rec["conforming"]["objective_mm"]
        assert set(rec["mask_check"]) >= {"feature_width_mm", "gap_mm", "unwired_islands"}
    same = r["intuitive_same_area"]
    assert same["conforming"]["mask"] == "mask_intuitive_same_area.dxf"
    # the headline is the masks' values; the level set's own contour stays beside it
    gain = 100 * (r["objective_sharp_mm"] / r["intuitive"]["objective_sharp_mm"] - 1)
    assert r["improvement_percent"] == pytest.approx(gain, rel=1e-12)
    assert r["objective_levelset_sharp_mm"] == r["conforming_levelset"]["objective_mm"]
    # the intuitive half-plane: one island on the frame, nothing narrow
    check = r["intuitive"]["mask_check"]
    assert check["islands"] == 1 and check["unwired_islands"]["count"] == 0 and check["pass"]


def test_solve_mask_gives_the_runs_sharp_value(run, tmp_path):
    """The same polygons read from the same file, the same gmsh mesh and a cold solve: the
    value is the run's to solver round-off (measured: equal to the last digit)."""
    r = json.loads((run / "result.json").read_text())
    out = tmp_path / "mask.json"
    assert (
        main(["solve", str(SMALL_CASE1), "--mask", str(run / "mask.dxf"), "--json", str(out)]) == 0
    )
    rec = json.loads(out.read_text())
    assert rec["objective_sharp_mm"] == pytest.approx(r["objective_sharp_mm"], rel=1e-9)
    # the file read back is checked the same; only the run knows whether its drawing was
    # repaired before it was written
    drawn = r["mask_check"].pop("repaired_mm2")
    assert rec["mask_check"] == r["mask_check"]
    assert drawn is None or drawn > 0
    # --sharp of the run's level set draws, writes and solves the same mask
    out2, folder = tmp_path / "sharp.json", tmp_path / "sharp"
    design = ["--design", str(run / "levelset.npz"), "--out", str(folder)]
    assert main(["solve", str(SMALL_CASE1), "--sharp", *design, "--json", str(out2)]) == 0
    rec2 = json.loads(out2.read_text())
    assert rec2["objective_sharp_mm"] == pytest.approx(r["objective_sharp_mm"], rel=1e-9)
    assert rec2["objective_levelset_sharp_mm"] == pytest.approx(
        r["objective_levelset_sharp_mm"], rel=1e-9
    )
    assert (folder / "mask.dxf").is_file()
    # the Python API: the same records
    import dea_fenicsx

    cfg = dea_fenicsx.load_config(SMALL_CASE1)
    api = dea_fenicsx.solve(cfg, mask=run / "mask.dxf")
    assert api["objective_sharp_mm"] == pytest.approx(r["objective_sharp_mm"], rel=1e-9)
    with pytest.raises(ValueError, match="mask"):
        dea_fenicsx.solve(cfg, design=run / "levelset.npz", mask=run / "mask.dxf")


def test_solve_mask_under_mpirun_2_agrees(run, tmp_path):
    r = json.loads((run / "result.json").read_text())
    out = tmp_path / "mask.json"
    env = {**os.environ, "OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1"}
    env["OMPI_MCA_rmaps_base_oversubscribe"] = "1"
    cmd = ["mpirun", "-n", "2", sys.executable, "-m", "dea_fenicsx", "solve", str(SMALL_CASE1)]
    cmd += ["--mask", str(run / "mask.dxf"), "--json", str(out)]
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=600)
    assert res.returncode == 0, res.stderr
    # two ranks: the same mesh distributed, the solver's round-off (README: 1e-4 on designs)
    rec = json.loads(out.read_text())
    assert rec["objective_sharp_mm"] == pytest.approx(r["objective_sharp_mm"], rel=1e-6)


def test_bad_masks_exit_2_naming_the_flag(run, tmp_path, capsys):
    wrong = tmp_path / "wrong.dxf"
    m = mask.electrode_mask(
        levelset.Grid.square(0.01, 21),
        levelset.half_plane(levelset.Grid.square(0.01, 21), (0, 0), (1, 0)),
        config.load(SMALL_CASE1, overrides={"membrane.side_mm": 20.0}),
    )
    mask.write_dxf(m, wrong)  # a 20 mm membrane's mask
    assert main(["solve", str(SMALL_CASE1), "--mask", str(wrong)]) == 2
    assert "--mask" in capsys.readouterr().err
    not_dxf = tmp_path / "x.dxf"
    not_dxf.write_text("not a drawing\n")
    assert main(["solve", str(SMALL_CASE1), "--mask", str(not_dxf)]) == 2
    dxf = str(run / "mask.dxf")
    assert main(["solve", str(SMALL_CASE1), "--mask", dxf, "--sharp"]) == 2
    assert main(["solve", "positioner", "--sharp"]) == 2
    assert "one electrode" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------
# Clean polylines: Case I's design (optimize case1 at the default settings, main 0841330:
# 199 iterations, 6.652 mm smoothed) and a design with a grid-scale zig-zag
# ---------------------------------------------------------------------------------------
# the cleaning of the drawing alone (this level set predates the limits: its specks would
# be repaired away, polylines.repair)
CASE1 = config.load("case1", overrides={"design.min_feature_mm": 0, "design.min_area_mm2": 0})


def _free_curvature(m: mask.Mask) -> np.ndarray:
    """The turning curvature (1/mm) of every ring's vertices off the frame."""
    edge = shapely.MultiLineString([shapely.LineString(r) for r in m.membrane_mm])
    out = []
    for ring in m.rings:
        kappa = polylines.turning_curvature(ring)
        out.append(kappa[~polylines.on_edge(ring[:-1], edge, 1e-6)])
    return np.concatenate(out)


def test_case1_mask_has_no_grid_scale_zigzag_and_few_vertices():
    grid, phi = levelset.load_npz(DATA / "case1_levelset.npz")
    raw = mask.electrode_mask(grid, phi, CASE1, clean=False)
    m = mask.electrode_mask(grid, phi, CASE1)
    h = 1.5  # the grid spacing, prestretched (mm)
    # curvature radius at least half of a 2 mm minimum feature off the frame (contour: 0.01 mm)
    assert 1 / _free_curvature(raw).max() < 1.0 <= 1 / _free_curvature(m).max()
    # a cutter's vertex count: fewer than the contour's, at most one per h/4 of outline
    count = sum(len(r) - 1 for r in m.rings)
    perimeter = sum(shapely.LineString(r).length for r in m.rings)
    assert count < 0.6 * sum(len(r) - 1 for r in raw.rings) and count <= 4 * perimeter / h
    # the design's outline, to a fraction of the grid spacing, and its area to 1e-4
    for a, b in zip(raw.rings, m.rings, strict=True):
        assert shapely.LineString(a).hausdorff_distance(shapely.LineString(b)) < 0.2 * h
    assert m.area_mm2 == pytest.approx(raw.area_mm2, rel=1e-4)
    # the check of the mask: the two specks on the frame (5.7 mm^2), all wired
    back = maskcheck.MaskPolygons(
        maskcheck.rings_polygon(m.rings), shapely.box(-60, -60, 60, 60), "prestretched"
    )
    check = maskcheck.check(back, maskcheck.terminals(CASE1, "prestretched"), 1.0, 10.0)
    assert check["islands"] == 5 and check["unwired_islands"]["count"] == 0
    assert check["smallest_island_mm2"]["value"] == pytest.approx(5.7, abs=0.1)
    assert not check["smallest_island_mm2"]["pass"] and check["feature_width_mm"]["pass"]
    assert check["curvature_radius_mm"]["value"] == pytest.approx(1 / _free_curvature(m).max())


def test_a_grid_scale_zigzag_is_smoothed_away():
    """The edge x = 0 of a half plane shifted by +-0.3 grid spacings row by row: a zig-zag
    of wavelength 2 h, 0.9 mm peak to peak prestretched."""
    grid = levelset.Grid.square(CASE1.half, 81)
    phi = levelset.half_plane(grid, (0.0, 0.0), (1.0, 0.0))
    phi = phi + 0.3 * grid.dx * (-1.0) ** np.indices(phi.shape)[0]
    raw = mask.electrode_mask(grid, phi, CASE1, clean=False)
    m = mask.electrode_mask(grid, phi, CASE1)
    assert 1 / _free_curvature(raw).max() < 1.0 <= 2.0 < 1 / _free_curvature(m).max()
    # away from the frame, where the contact points stay, the zig-zag is a tenth of itself
    mid = [r[(np.abs(r[:, 1]) < 45) & (r[:, 0] > -50), 0] for r in (raw.outers[0], m.outers[0])]
    assert np.ptp(mid[0]) == pytest.approx(0.9) and np.ptp(mid[1]) < 0.12
    assert len(m.outers[0]) < 0.35 * len(raw.outers[0])
