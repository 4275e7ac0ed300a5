"""Every demo in demos/ runs with its small settings, serial and under mpirun -n 2.

Demos are discovered by glob (``demos/*.py`` without a leading underscore), so demos added
later are covered without touching this file; each must accept ``--small`` and
``--out DIR`` (see demos/README.md). Known demos additionally get their outputs checked.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DEMOS = sorted(p for p in (ROOT / "demos").glob("*.py") if not p.name.startswith("_"))
NPROCS = (1, 2)
TIMEOUT = 600

# files that a demo's --small run must leave in its output folder
EXPECTED = {
    "mesh_convergence": ["convergence.csv", "convergence.png", "summary.json"],
    "robust_design": [
        "robust_design.csv",
        "robust_design.json",
        "robust_design.png",
        "tradeoff.csv",
        "tradeoff.png",
        "6kV/result.json",
        "robust/result.json",
        "breakdown/result.json",
        "free/result.json",
        "tension0/result.json",
    ],
    "positioner": [
        "run/result.json",
        "run/mask.dxf",
        "run/pattern.png",
        "run/deformed.png",
        "run/fields_x.png",
        "run/fields_y.xdmf",
        "workspace.png",
        "workspace.json",
    ],
    "circle_convergence": ["convergence.csv", "convergence.png", "summary.json"],
    "plate": [
        "run/result.json",
        "run/pattern.png",
        "run/deformed.png",
        "run/fields_x.png",
        "plate.json",
    ],
    "viscoelastic_timestep": ["convergence.csv", "convergence.png", "summary.json"],
    "viscoelastic_design": [
        "curves.png",
        "gains.json",
        "gains.csv",
        "t0.5/result.json",
        "t0.5/response.png",
        "equilibrium/result.json",
    ],
    "area_fraction_study": [
        "area_fraction.csv",
        "area_fraction.png",
        "f0.40/result.json",
        "f0.40/history.csv",
        "f0.45/levelset.npz",
    ],
}


@pytest.fixture(scope="module")
def run_demo(tmp_path_factory):
    """Run a demo once per (demo, nproc); cache the process, its folder and start time."""
    cache: dict[tuple[str, int], tuple[subprocess.CompletedProcess, Path, float]] = {}

    def run(stem: str, nproc: int):
        key = (stem, nproc)
        if key not in cache:
            out = tmp_path_factory.mktemp(f"{stem}-np{nproc}")
            cmd = [sys.executable, str(ROOT / "demos" / f"{stem}.py"), "--small", "--out", str(out)]
            if nproc > 1:
                cmd = ["mpirun", "-n", str(nproc), *cmd]
            env = {
                **os.environ,
                "DEA_DEMO_SMALL": "1",
                "MPLBACKEND": "Agg",
                "OMPI_ALLOW_RUN_AS_ROOT": "1",
                "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1",
                "OMPI_MCA_rmaps_base_oversubscribe": "1",
            }
            started = time.time() - 1.0
            proc = subprocess.run(
                cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=TIMEOUT
            )
            cache[key] = (proc, out, started)
        return cache[key]

    return run


def _tail(proc: subprocess.CompletedProcess, n: int = 3000) -> str:
    return f"stdout:\n{proc.stdout[-n:]}\nstderr:\n{proc.stderr[-n:]}"


def test_demos_found():
    assert {"mesh_convergence", "area_fraction_study"} <= {p.stem for p in DEMOS}


@pytest.mark.slow
@pytest.mark.parametrize("nproc", NPROCS, ids=lambda n: f"np{n}")
@pytest.mark.parametrize("demo", DEMOS, ids=lambda p: p.stem)
def test_demo_runs_small(run_demo, demo, nproc):
    proc, out, started = run_demo(demo.stem, nproc)
    assert proc.returncode == 0, f"{demo.name} -n {nproc} failed:\n{_tail(proc)}"
    assert proc.stdout.strip(), f"{demo.name} printed nothing"
    files = [p for p in out.rglob("*") if p.is_file()]
    if not files:
        # tolerated: a demo that ignores --out and writes to demos/output/<name>/
        default = ROOT / "demos" / "output" / demo.stem
        files = [p for p in default.rglob("*") if p.is_file() and p.stat().st_mtime >= started]
        assert files, f"{demo.name} wrote nothing into {out} (nor into {default})"
        warnings.warn(f"{demo.name} ignores --out (writes to {default})", stacklevel=1)
    for name in EXPECTED.get(demo.stem, []):
        assert (out / name).is_file(), f"{demo.name} -n {nproc}: {name} missing"
    # rank 0 should print alone: a doubled first line means every rank prints
    if nproc > 1:
        head = proc.stdout.strip().splitlines()[0]
        if proc.stdout.count(head) > 1:
            warnings.warn(f"{demo.name}: output printed by more than one rank", stacklevel=1)


def _rates(stdout: str) -> dict[int, float]:
    found = re.findall(r"observed convergence rate P(\d+): (\S+)", stdout)
    return {int(k): float(v) for k, v in found}


def _table(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow
@pytest.mark.parametrize("nproc", NPROCS, ids=lambda n: f"np{n}")
def test_mesh_convergence_rates(run_demo, nproc):
    proc, out, _ = run_demo("mesh_convergence", nproc)
    assert proc.returncode == 0, _tail(proc)
    rates = _rates(proc.stdout)
    assert set(rates) == {1, 2}, proc.stdout
    for k, rate in rates.items():
        assert math.isfinite(rate) and rate > 0, f"P{k} rate {rate}"
    # with a resolved transition: P1 about 2, P2 clearly higher
    assert 1.5 < rates[1] < 2.6
    assert rates[2] > 2.5
    rows = _table(out / "convergence.csv")
    finest = max(int(r["n"]) for r in rows)
    err = {int(r["degree"]): float(r["error_mm"]) for r in rows if int(r["n"]) == finest}
    assert err[2] < err[1], f"P2 error {err[2]} not below P1 error {err[1]} at n = {finest}"
    summary = json.loads((out / "summary.json").read_text())
    assert 3.0 < summary["reference_mm"] < 10.0  # a few mm towards +x


@pytest.mark.slow
def test_mesh_convergence_serial_equals_mpirun(run_demo):
    serial = _table(run_demo("mesh_convergence", 1)[1] / "convergence.csv")
    parallel = _table(run_demo("mesh_convergence", 2)[1] / "convergence.csv")
    assert len(serial) == len(parallel)
    for a, b in zip(serial, parallel, strict=True):
        ja, jb = float(a["displacement_mm"]), float(b["displacement_mm"])
        assert jb == pytest.approx(ja, rel=1e-6), (a["degree"], a["n"])


@pytest.mark.slow
@pytest.mark.parametrize("nproc", NPROCS, ids=lambda n: f"np{n}")
def test_area_fraction_study_table(run_demo, nproc):
    proc, out, _ = run_demo("area_fraction_study", nproc)
    assert proc.returncode == 0, _tail(proc)
    rows = _table(out / "area_fraction.csv")
    assert [float(r["area_fraction_target"]) for r in rows] == [0.40, 0.45]
    for r in rows:
        assert int(r["iterations"]) == 3
        assert math.isfinite(float(r["displacement_mm"]))
        assert 3.0 < float(r["intuitive_mm"]) < 10.0
    assert "paper:" in proc.stdout
