"""``dea-fenicsx bench`` at small settings: the JSON's structure and sanity (no timings)."""

import json
import math

import pytest
from mpi4py import MPI

from dea_fenicsx.app import bench
from dea_fenicsx.app.cli import main
from dea_fenicsx.linalg import schur

PARTS = {"state", "adjoint", "gradient", "levelset", "io", "other"}


def _check_mesh(m, n, iterations, moved=True):
    assert m["n"] == n
    assert m["cells"] == 4 * n * n or m["cells"] == 2 * n * n
    assert m["dofs"] > 2 * (n + 1) ** 2
    assert m["iterations"] == iterations
    assert set(m["split_median_s"]) == PARTS
    for key in ("median_s", "min_s", "mean_s", "median_cpu_s", "build_s"):
        assert math.isfinite(m[key]) and m[key] >= 0, key
    assert 0 < m["min_s"] <= m["median_s"]
    assert all(v >= 0 for v in m["split_median_s"].values())
    # the state solve is the bulk of an iteration and is inside it
    assert 0 < m["split_median_s"]["state"] <= m["median_s"] * 1.5
    assert m["split_median_s"]["adjoint"] > 0
    # an iteration counts from the previous one's end: the very first has no level-set move
    assert m["split_median_s"]["levelset"] > 0 or not moved
    assert m["state_solves"] >= iterations
    # a multiplier search per trial design, each at least one advection (none before the
    # first move)
    assert m["multiplier_searches_mean"] >= (1 if moved else 0)
    assert m["advections_mean"] >= m["multiplier_searches_mean"]
    assert 0 < m["snes_iterations_mean"] < 25
    # a warm solve factorises the new design's tangent at most once per SNES step (none when
    # the predictor already converges: a step that barely moved the design)
    assert 0 <= m["tangent_factorisations_mean"] <= m["snes_iterations_mean"] + 1
    # the chord steps: the warm solves' other steps, never more than all of them (all of
    # them where a small design change is solved on the predictor's factorisation)
    assert 0 <= m["chord_steps_mean"] <= m["snes_iterations_mean"]
    # every adjoint takes GMRES iterations with the state's factorisation or a factorisation
    assert 0 <= m["adjoint_factorisations_mean"] <= 1
    assert m["adjoint_krylov_iterations_mean"] + m["adjoint_factorisations_mean"] >= 1
    assert math.isfinite(m["objective_mm"])
    assert m["peak_rss_mib"] > 0
    # each rank's own medians: the slowest rank's parts are the split's
    ranks = m["split_median_s_by_rank"]
    assert len(ranks) == MPI.COMM_WORLD.size and all(set(r) == PARTS | {"wall"} for r in ranks)
    for p in PARTS:
        assert max(r[p] for r in ranks) <= m["split_median_s"][p] * (1 + 1e-12) + 1e-12


@pytest.mark.mpi
def test_bench_record_structure():
    rec = bench.run([8], iterations=2, warmup=1, grid=41)
    assert rec["case"] == "case1" and rec["iterations"] == 2 and rec["warmup"] == 1
    assert rec["mpi_size"] >= 1
    assert len(rec["meshes"]) == 1
    _check_mesh(rec["meshes"][0], 8, 2)
    assert rec["meshes"][0]["grid"] == [41, 41]
    assert "dolfinx" in rec["versions"] and rec["petsc_prefix"]
    json.dumps(rec)  # JSON-serialisable


def test_bench_cli_json(tmp_path, capsys):
    out = tmp_path / "bench.json"
    args = "bench --mesh 6 8 --grid 41 --iterations 1 --warmup 0 --json".split() + [str(out)]
    assert main(args) == 0
    printed = json.loads(capsys.readouterr().out)
    rec = json.loads(out.read_text())
    assert printed == rec
    assert [m["n"] for m in rec["meshes"]] == [6, 8]
    for m, n in zip(rec["meshes"], (6, 8), strict=True):
        _check_mesh(m, n, 1, moved=False)
    assert rec["meshes"][1]["dofs"] > rec["meshes"][0]["dofs"]


def test_bench_rejects_bad_arguments(capsys):
    assert main(["bench", "--mesh", "2"]) == 2
    assert "--mesh" in capsys.readouterr().err


def test_bench_diagonal_and_serial_solver(capsys):
    """``--diagonal right`` halves the cells; the record names the linear solver it used."""
    args = "bench --mesh 6 --grid 41 --iterations 1 --warmup 0 --diagonal right".split()
    assert main(args) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["mesh_diagonal"] == "right" and rec["meshes"][0]["cells"] == 2 * 6 * 6
    if rec["mpi_size"] == 1:
        assert rec["petsc_options"]["pc_factor_mat_solver_type"] == "cholmod"
        assert rec["petsc_options"]["pc_type"] == "cholesky"
    else:
        assert rec["petsc_options"]["pc_python_type"] == schur.PYTHON_TYPE


def test_quality_benchmark_small(tmp_path, capsys):
    """``bench --quality`` at small settings: every run converges, the area meets its mode,
    the improvements are those of the sharp objectives, and the table is printed."""
    path = tmp_path / "quality.json"
    args = "bench --quality --cases case1 --generated 1 --mesh 12 --grid 41 --json"
    assert main([*args.split(), str(path)]) == 0
    rows = json.loads(path.read_text())["runs"]
    assert [(r["case"], r["mode"]) for r in rows] == [
        ("case1", "equal"),
        ("case1", "at-most"),
        ("generated0", "equal"),
        ("generated0", "at-most"),
    ]
    for r in rows:
        # convergence on this coarse grid is asserted in test_optimize; here the stop
        assert r["iterations"] <= 400 and r["reason"], r
        f = r["area_fraction_target"]
        # sharp area of the conforming mesh's electrode cells: the grid area to a few cells
        if r["mode"] == "equal":
            assert abs(r["area_fraction"] - f) < 0.02 * f, r
        else:
            assert r["area_fraction"] < 1.02 * f, r
        gain = 100 * (r["optimized_sharp_mm"] - r["intuitive_sharp_mm"]) / r["intuitive_sharp_mm"]
        assert r["improvement_percent"] == pytest.approx(gain)
        # the masks' values, the contour's beside them (a grid spacing apart at most)
        assert r["sharp_of"] == "mask" and r["mask_check"]["unwired_islands"]["count"] >= 0
        assert r["optimized_contour_sharp_mm"] == pytest.approx(r["optimized_sharp_mm"], rel=0.05)
    assert "| case1 | equal |" in capsys.readouterr().out


def test_generated_cases_are_reproducible_and_valid():
    from dea_fenicsx.optim.quality import generated_case

    for seed in range(8):
        a, b = generated_case(seed), generated_case(seed)
        assert a == b and 1 <= len(a.targets) <= 4 and 0.3 <= a.area_fraction <= 0.6
        assert a.material == ("gent" if seed % 2 else "neo-hookean")


def test_time_steps_benchmark_small(tmp_path, capsys):
    """``bench --time-steps``: a march and its adjoint per step count, the snapshots'
    memory growing with the steps, beside Case I's iteration."""
    out = tmp_path / "t.json"
    assert main(["bench", "--mesh", "8", "--time-steps", "1", "2", "--json", str(out)]) == 0
    rec = json.loads(out.read_text())
    assert rec["benchmark"].startswith("time history") and rec["mesh_n"] == 8
    assert rec["hyperelastic_iteration_s"] > 0
    one, two = rec["histories"]
    assert (one["steps"], two["steps"]) == (1, 2)
    for row in (one, two):
        assert row["forward_s"] > 0 and row["adjoint_s"] > 0
        assert row["fixed_point_iterations_mean"] >= 1 and row["snes_iterations"] >= row["steps"]
        assert row["per_hyperelastic_iteration"] == pytest.approx(
            row["forward_adjoint_s"] / rec["hyperelastic_iteration_s"]
        )
    # one more step stored: the initial state and every step (displacement, C_v per branch)
    assert two["snapshot_mib"] == pytest.approx(one["snapshot_mib"] * 3 / 2)
    for steps, bad in ((["0"], "0"), (["4", "2000000"], "2000000")):
        assert main(["bench", "--mesh", "8", "--time-steps", *steps]) == 2
        assert (
            f"--time-steps {bad}: each must be an integer in [1, 1e+06]" in capsys.readouterr().err
        )
    assert main(["bench", "--grid", "2"]) == 2  # named as typed, not as the config key
    assert "--grid 2: must lie in [11, 4097]" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("flags", "words"),
    [
        (["--seed", "3"], "bench --seed: only with --quality"),
        (["--modes", "equal"], "bench --modes: only with --quality"),
        (["--cases", "case2"], "bench --cases: only with --quality"),
        (["--generated", "1"], "bench --generated: only with --quality"),
        (["--quality", "--startup"], "bench --startup: not with --quality"),
        (["--quality", "--time-steps", "2"], "bench --time-steps: not with --quality"),
        # the value named (it read '--iterations must be >= 1 and --warmup >= 0')
        (["--iterations", "0"], "--iterations 0: must be at least 1"),
        (["--warmup", "-1"], "--warmup -1: must be at least 0"),
    ],
)
def test_bench_refuses_the_other_modes_flags(flags, words, capsys):
    """``bench --seed 3`` (or ``--modes``, ``--cases``, ``--generated``) timed Case I's
    iteration as if the flag were not there; ``--quality --startup`` dropped ``--startup``;
    a count out of range is named with its value."""
    assert main(["bench", "--mesh", "6", "--iterations", "1", "--warmup", "0", *flags]) == 2
    assert words in capsys.readouterr().err
