"""The several-electrode run end to end (issue 19), on the positioner at small settings:
optimize (sharp check, pictures, masks), the sweeps, serial == mpirun -n 2, resume."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dea_fenicsx.app import mask, maskfile
from dea_fenicsx.app.cli import main

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "tests" / "data" / "small_positioner.toml"
ENV = {**os.environ, "OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1"}
QUICK = ["--no-verify", "--no-report", "-q"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("positioner") / "run"
    assert main(["optimize", str(SMALL), "--out", str(out), "-q"]) == 0
    return out, json.loads((out / "result.json").read_text())


def test_optimised_positioner_beats_the_intuitive_one_in_every_load_case(run):
    out, r = run
    assert r["converged"] and r["reason"] in ("converged", "step below tolerance")
    assert r["improvement_basis"] == "sharp"
    for case, ref in zip(r["load_cases"], r["intuitive"]["load_cases"], strict=True):
        assert case["objective_sharp_mm"] > ref["objective_sharp_mm"] > 1.0, case["name"]
        assert case["improvement_percent"] > 5.0
        # smoothed and sharp agree to a few per cent at these settings
        assert case["objective_sharp_mm"] == pytest.approx(case["objective_mm"], rel=0.08)
    for name, f in r["area_fractions"].items():
        assert f == pytest.approx(r["area_fraction_targets"][name], rel=5e-3)
    assert r["conforming"]["electrode_area_fractions"]["A"] == pytest.approx(0.3, rel=0.02)


def test_mask_has_a_layer_per_electrode_and_holds_the_gap(run):
    out, r = run
    rings = maskfile.read_dxf_electrodes(out / "mask.dxf")
    assert sorted(rings) == ["A", "B"] and all(rings.values())
    gap = maskfile.dxf_min_gap(out / "mask.dxf")
    assert gap >= 1.0 and gap == pytest.approx(r["mask_min_gap_mm"])
    svg = (out / "mask.svg").read_text()
    assert 'id="electrode_A"' in svg and 'id="electrode_B"' in svg
    for name in ("pattern.png", "deformed.png", "levelsets.npz", "history.csv"):
        assert (out / name).stat().st_size > 0, name


def test_history_and_evolution_show_both_electrodes(run):
    """history.png and evolution.gif of a several-electrode run: the snapshots stacked,
    every 5 iterations; each electrode drawn in its own colour (mask.svg's)."""
    import imageio.v3 as iio

    out, r = run
    snaps = np.load(out / "snapshots.npz")["phi"]
    grid_shape = np.load(out / "levelsets.npz")["phi"].shape[1:]
    assert snaps.shape == ((r["iterations"] - 1) // 5 + 1, 2, *grid_shape)
    gif = iio.imread(out / "evolution.gif")
    assert gif.shape[0] >= 2
    for name in ("history.png", "evolution.gif"):
        image = iio.imread(out / name)[..., :3] if name.endswith("png") else gif[-1]
        for colour in mask.ELECTRODE_COLOURS[:2]:
            rgb = np.array([int(colour[k : k + 2], 16) for k in (1, 3, 5)])
            share = np.mean(np.all(np.abs(image.astype(int) - rgb) <= 8, axis=-1))
            assert share > 0.01, (name, colour, share)


def test_ring_gap_measures_the_distance_of_two_outlines():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]], dtype=float)
    assert maskfile.ring_gap([square], [square + [2.5, 0.5]]) == pytest.approx(1.5)
    assert maskfile.ring_gap([square], [square + [1.3, 1.4]]) == pytest.approx(np.hypot(0.3, 0.4))


def test_workspace_sweep_and_electrode_voltage_sweep(run):
    out, _ = run
    assert main(["sweep", "workspace", str(out), "--steps", "2", "-q"]) == 0
    result = json.loads((out / "sweep_workspace.json").read_text())
    assert result["optimized_area_mm2"] > result["intuitive_area_mm2"] > 1.0
    rows = list(csv.DictReader((out / "sweep_workspace.csv").open()))
    assert len(rows) == 2 * 9
    # driving A alone moves the centre along +x more than sideways, B alone along +y
    last = {(r["design"], r["V_A_kV"], r["V_B_kV"]): r for r in rows}
    a_only = last[("optimized", "6.0", "0.0")]
    assert float(a_only["ux_mm"]) > abs(float(a_only["uy_mm"]))
    args = ["sweep", "voltage", str(out), "--electrode", "B", "--to", "6", "--steps", "3", "-q"]
    assert main(args) == 0
    rows = list(csv.DictReader((out / "sweep_voltage_B.csv").open()))
    uy = [float(r["optimized_uy_mm"]) for r in rows]
    assert uy[0] == pytest.approx(0.0, abs=1e-6) and np.all(np.diff(uy) > 0)
    assert [r["V_A_kV"] for r in rows] == ["0.0"] * 4  # the held electrode, recorded
    # A held at 3 kV: recorded in each row, and its first row is A's own push at 3 kV
    assert main([*args, "--hold", "A=3"]) == 0
    held = list(csv.DictReader((out / "sweep_voltage_B.csv").open()))
    assert [r["V_A_kV"] for r in held] == ["3.0"] * 4
    a_only = last[("optimized", "3.0", "0.0")]
    assert float(held[0]["optimized_ux_mm"]) == pytest.approx(float(a_only["ux_mm"]), rel=1e-6)
    assert main(["sweep", "voltage", str(out), "-q"]) == 2  # several electrodes: --electrode


def _history(folder: Path) -> dict[str, np.ndarray]:
    rows = list(csv.DictReader((folder / "history.csv").open()))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0] if k != "step_s"}


def _optimize(out: Path, *extra, nproc: int = 1) -> None:
    cmd = [sys.executable, "-m", "dea_fenicsx", "optimize", str(SMALL), "--out", str(out)]
    cmd += [*QUICK, *extra]
    if nproc > 1:
        cmd = ["mpirun", "-n", str(nproc), *cmd]
    res = subprocess.run(cmd, capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=600)
    assert res.returncode == 0, res.stderr


def test_serial_equals_mpirun_2_and_resume_reproduces_the_run(tmp_path):
    _optimize(tmp_path / "serial", "--max-iter", "20")
    _optimize(tmp_path / "parallel", "--max-iter", "20", nproc=2)
    _optimize(tmp_path / "resumed", "--max-iter", "10")
    _optimize(tmp_path / "resumed", "--max-iter", "20", "--resume")
    serial = _history(tmp_path / "serial")
    assert len(serial["objective_mm"]) == 20 and "area_B" in serial
    # every accepted iterate holds both areas (area_tol 0.5 %)
    for name in ("area_A", "area_B"):
        assert np.all(np.abs(serial[name] - 0.3) <= 0.005 * 0.3), serial[name]
    # each electrode's multiplier: the first one's is lagrange_multiplier, the other its own
    np.testing.assert_array_equal(serial["multiplier_A"], serial["lagrange_multiplier"])
    assert np.any(serial["multiplier_B"] != serial["multiplier_A"])
    keys = ("objective_mm", "area_A", "area_B", "objective_x_mm", "lagrange_multiplier")
    for other in ("parallel", "resumed"):
        h = _history(tmp_path / other)
        for key in (*keys, "multiplier_B"):
            np.testing.assert_allclose(h[key], serial[key], rtol=1e-6, err_msg=f"{other} {key}")


def test_a_checkpoint_without_the_multiplier_columns_resumes(tmp_path):
    """A checkpoint written before the per-electrode multipliers were recorded resumes
    (twice) in its own format: no row without a value, history.png as then."""
    out = tmp_path / "old"
    _optimize(out, "--max-iter", "6")
    for name in ("checkpoint.npz", "checkpoint.prev.npz"):
        data = dict(np.load(out / name))
        names = [str(n) for n in data["extra_names"]]
        keep = [i for i, n in enumerate(names) if not n.startswith("multiplier_")]
        data["extra_names"] = np.array([names[i] for i in keep], dtype=str)
        data["extra"] = data["extra"][:, keep]
        np.savez(out / name, **data)
    _optimize(out, "--max-iter", "9", "--resume")
    _optimize(out, "--max-iter", "11", "--resume")
    h = _history(out)
    assert len(h["objective_mm"]) == 11 and "area_B" in h and "multiplier_B" not in h
    assert np.all(np.isfinite(h["area_B"]))
    assert main(["report", str(out), "--only", "history", "-q"]) == 0
    assert (out / "history.png").stat().st_size > 0


def test_history_csv_of_rows_with_other_columns_keeps_the_common_ones():
    """A coarse level resumed from a checkpoint of before the multiplier columns, finer
    levels with them: history.csv has the columns every row has, no empty cell."""
    from dea_fenicsx.app import electrodes

    rows = [
        {"iteration": 0, "objective_mm": 1.0, "area_A": 0.3},
        {"iteration": 1, "objective_mm": 2.0, "area_A": 0.3, "multiplier_A": 0.1},
    ]
    lines = electrodes.history_text(rows).splitlines()
    assert lines == ["iteration,objective_mm,area_A", "0,1.0,0.3", "1,2.0,0.3"]


def test_report_redraws_a_several_electrode_run(run, monkeypatch):
    """Without solving the intuitive design first (the pictures solve what they draw)."""
    from dea_fenicsx.app import electrodes

    def no_record(*args, **kwargs):
        raise AssertionError("report solved a design's record")

    monkeypatch.setattr(electrodes, "cold_record", no_record)
    out, _ = run
    (out / "pattern.png").unlink()
    (out / "mask.dxf").unlink()
    assert main(["report", str(out), "-q"]) == 0
    assert (out / "pattern.png").stat().st_size > 0
    assert maskfile.dxf_min_gap(out / "mask.dxf") >= 1.0


def test_report_draws_the_masks_in_the_reference_configuration_when_asked(run):
    out, _ = run

    def extent() -> float:
        rings = maskfile.read_dxf_electrodes(out / "mask.dxf")
        return max(float(np.abs(r).max()) for rs in rings.values() for r in rs)

    try:
        assert main(["report", str(out), "--only", "mask", "--reference", "-q"]) == 0
        assert extent() <= 20.0 + 1e-6  # the 40 mm square
        assert main(["report", str(out), "--only", "mask", "--min-feature", "1.5", "-q"]) == 0
        assert 40.0 < extent() <= 60.0 + 1e-6  # prestretched 3 x 3
    finally:
        assert main(["report", str(out), "--only", "mask", "-q"]) == 0


def test_report_only_history_reads_the_folder_without_a_solve(run, capfd, monkeypatch):
    """The course pictures read the folder's files: no problem built, no solve."""
    from dea_fenicsx.optim.analysis import Problem

    out, _ = run
    (out / "history.png").unlink()

    def no_problem(*args, **kwargs):
        raise AssertionError("report --only history built the problem")

    monkeypatch.setattr(Problem, "build", no_problem)
    before = {n: (out / n).stat().st_mtime_ns for n in ("pattern.png", "mask.dxf", "fields_x.png")}
    assert main(["report", str(out), "--only", "history"]) == 0
    assert "history.png" in capfd.readouterr().err
    assert main(["report", str(out), "--only", "history", "-q"]) == 0
    assert (out / "history.png").stat().st_size > 0
    assert before == {n: (out / n).stat().st_mtime_ns for n in before}


def _cells_deep_in(h5, name: str) -> np.ndarray:
    """The cells whose three nodes are all wholly in electrode ``name`` (indicator 1)."""
    cells = h5["Mesh/mesh/topology"][()]
    chi = h5[f"Function/chi_{name}/0"][()].ravel()
    return np.all(chi[cells] >= 1.0 - 1e-12, axis=1)


def test_each_load_case_has_its_field_maps_with_only_its_electrodes_driven(run):
    """fields_<case>.png and .xdmf of each load case; the true field against the closed
    form of a uniform membrane: V / (H lambda3) under the driven electrode, 0 under the
    one at 0 V (the maps scale each electrode by its own voltage); report --only fields
    redraws them alone."""
    import h5py

    out, _ = run
    volts = {"x": {"A": 6.0, "B": 0.0}, "y": {"A": 0.0, "B": 6.0}}
    for case, kv in volts.items():
        for ext in ("png", "xdmf", "h5"):
            assert (out / f"fields_{case}.{ext}").stat().st_size > 0, (case, ext)
        with h5py.File(out / f"fields_{case}.h5", "r") as h5:
            field = h5["Function/true_field_MV_m/0"][()].ravel()
            lam3 = h5["Function/lambda3/0"][()].ravel()
            for name, v in kv.items():
                deep = _cells_deep_in(h5, name)
                assert deep.sum() >= 10, (case, name)
                expected = v * 1e3 / (1e-3 * lam3[deep]) * 1e-6  # 1 mm thick, MV/m
                np.testing.assert_allclose(field[deep], expected, rtol=1e-10, atol=1e-12)
    before = {n: (out / n).stat().st_mtime_ns for n in ("pattern.png", "mask.dxf", "fields_x.png")}
    (out / "fields_y.png").unlink()
    assert main(["report", str(out), "--only", "fields", "-q"]) == 0
    assert (out / "fields_y.png").stat().st_size > 0
    assert (out / "fields_x.png").stat().st_mtime_ns > before.pop("fields_x.png")
    assert before == {n: (out / n).stat().st_mtime_ns for n in before}


def test_several_electrodes_without_an_acceptable_step_end_after_one_restart():
    """As with one electrode: every trial rejected from the 4th design on, the step halves to
    a stall, restarts once, then takes one ladder along the unregularised shape gradients,
    and the next stall ends the run."""
    from mpi4py import MPI

    from dea_fenicsx import config
    from dea_fenicsx.optim.analysis import Problem
    from dea_fenicsx.optim.optimizer import Optimizer

    opt = Optimizer(Problem.build(config.load(SMALL), MPI.COMM_WORLD))
    rows, accept, densities = [], opt.acceptance.accept, opt.trials.densities
    unregularised = []

    def counted(phis, grads, regularize=True):
        unregularised.append(not regularize)
        return densities(phis, grads, regularize)

    opt.acceptance.accept = lambda *args: len(rows) < 4 and accept(*args)
    opt.trials.densities = counted
    run = opt.run(callback=lambda row, phis: rows.append(row))
    assert len(run.history) == 4 and run.reason == "step below tolerance"
    assert sum(unregularised) == 1
    assert run.rejected <= 3 * 7  # three ladders from at most 0.5 mm to 0.01 mm


def test_hold_refuses_the_swept_electrode_a_name_twice_and_unknown_names():
    """``--hold A=3`` with ``--electrode A`` ran the sweep silently (A swept anyway), ``--hold
    B=3 B=4`` kept the last value, and unknown names were listed as ``['A', 'B']``."""
    from dea_fenicsx import load_config
    from dea_fenicsx.app.sweep_electrodes import held_voltages
    from dea_fenicsx.config import ConfigError

    cfg = load_config("positioner")
    assert held_voltages(cfg, 0, ["B=3"]) == [0.0, 3e3]
    with pytest.raises(ConfigError, match="A is the swept electrode"):
        held_voltages(cfg, 0, ["A=3"])
    with pytest.raises(ConfigError, match="B is held twice"):
        held_voltages(cfg, 0, ["B=3", "B=4"])
    with pytest.raises(ConfigError, match=r"one of A, B$"):
        held_voltages(cfg, 0, ["C=3"])


@pytest.mark.parametrize("flag", [["--hold", "B=3"], ["--hold"], ["--smoothed"]])
def test_sweep_voltage_refuses_electrode_flags_without_electrode(tmp_path, flag, capsys):
    """``sweep voltage RUN --hold B=3`` of a one-electrode run ignored the flag silently."""
    assert main(["sweep", "voltage", str(tmp_path), *flag]) == 2
    assert f"{flag[0]}: only with --electrode NAME" in capsys.readouterr().err
