"""``solver.backend``: the fast path (C helpers) against DOLFINx + PETSc only, the fallback
when the C build is disabled (``DEA_FENICSX_NO_C``), and the command line without C."""

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import Told
from mpi4py import MPI

from dea_fenicsx import config
from dea_fenicsx.linalg import backend, clib
from dea_fenicsx.optim.adjoint import Adjoint
from dea_fenicsx.optim.analysis import Problem
from dea_fenicsx.state import FIELDSPLIT_SOLVER

ROOT = Path(__file__).resolve().parents[1]
SMALL_CASE1 = ROOT / "tests" / "data" / "small_case1.toml"


def _objective_and_gradients(cfg: config.Config) -> tuple[list[float], list[np.ndarray]]:
    """Case I's objective and grid gradient for the intuitive design, then for a perturbed
    one (a warm solve and the adjoint's GMRES or refactorisation, as in the optimiser)."""
    problem = Problem.build(cfg, MPI.COMM_WORLD)
    adjoint = Adjoint(problem.state)
    phi = problem.intuitive()
    objectives, gradients = [], []
    for design in (phi, phi + 2e-4 * np.cos(200 * problem.grid.Y)):
        problem.solve(design)
        objectives.append(problem.state.objective())
        gradients.append(adjoint.grid_gradient(problem.transfer))
    return objectives, gradients


# the fast backend's assembly with PETSc's elimination of lambda3 instead of CondensedPC
FAST_FIELDSPLIT = FIELDSPLIT_SOLVER  # with solver.condense = false


@pytest.mark.mpi
@pytest.mark.parametrize("reuse", [1e-2, 0.0], ids=["adjoint-gmres", "adjoint-refactorised"])
@pytest.mark.parametrize(
    "backend, options", [("petsc", {}), ("fast", FAST_FIELDSPLIT)], ids=["petsc", "fieldsplit"]
)
def test_case1_is_the_same_on_both_backends(reuse, backend, options):
    """Objective and gradient of small Case I on the petsc backend (PCFIELDSPLIT, MUMPS),
    and on the fast one with PCFIELDSPLIT instead of its own condensation, equal those of
    the fast backend to 1e-8 relative, serial and on several ranks."""
    if clib.disabled():
        pytest.skip("the fast backend is disabled (DEA_FENICSX_NO_C)")
    cfg = config.load(SMALL_CASE1)
    cfg = config.replace(cfg, strategies={**cfg.strategies, "adjoint_reuse_rtol": reuse})
    fast = _objective_and_gradients(config.replace(cfg, backend="fast"))
    strategies = {**cfg.strategies, "condense": not options}
    other = config.replace(
        cfg,
        backend=backend,
        petsc_options={**cfg.petsc_options, **options},
        strategies=strategies,
    )
    plain = _objective_and_gradients(other)
    for j_fast, j_plain in zip(fast[0], plain[0], strict=True):
        assert j_fast < 0 and abs(j_plain - j_fast) <= 1e-8 * abs(j_fast)
    for g_fast, g_plain in zip(fast[1], plain[1], strict=True):
        assert np.linalg.norm(g_plain - g_fast) <= 1e-8 * np.linalg.norm(g_fast)


def test_backend_key_is_validated():
    raw = {
        "name": "t",
        "targets": [{"point_mm": [0.0, 0.0], "direction": [1.0, 0.0]}],
        "solver": {"backend": "fsat"},
    }
    with pytest.raises(config.ConfigError) as err:
        config.from_dict(raw)
    message = str(err.value)
    assert "solver.backend" in message and "['auto', 'fast', 'petsc']" in message
    assert "did you mean 'fast'" in message
    with pytest.raises(config.ConfigError, match="solver.backend"):
        config.replace(config.load(SMALL_CASE1), backend="cholmod")
    assert config.load(SMALL_CASE1).backend == "auto"


def test_disabled_c_build_falls_back_with_one_warning(monkeypatch):
    """With ``DEA_FENICSX_NO_C=1``: ``auto`` takes the petsc backend and warns once,
    ``fast`` fails naming the cause, and the C helpers refuse to load."""
    monkeypatch.setenv(clib.DISABLE_ENV, "1")
    monkeypatch.setattr(backend, "_warned", False)
    records = Told()
    logger = logging.getLogger(backend.__name__)
    logger.addHandler(records)
    try:
        assert backend.resolve("auto", MPI.COMM_WORLD) == "petsc"
        assert backend.resolve("auto", MPI.COMM_WORLD) == "petsc"
    finally:
        logger.removeHandler(records)
    assert len(records.messages) == 1 and clib.DISABLE_ENV in records.messages[0]
    with pytest.raises(clib.CBuildError, match="solver.backend = 'fast'.*DEA_FENICSX_NO_C"):
        backend.resolve("fast", MPI.COMM_WORLD)
    with pytest.raises(clib.CBuildError, match="DEA_FENICSX_NO_C"):
        clib.library()
    assert backend.resolve("petsc", MPI.COMM_WORLD) == "petsc"


def test_cholmod_header_is_found_or_named(monkeypatch):
    """``cholmod.h`` is found here (libsuitesparse-dev); where it is nowhere, the error
    names the folders searched."""
    assert Path(clib.cholmod_include(), "cholmod.h").is_file()
    monkeypatch.setattr(clib, "_CHOLMOD_DIRS", ())
    monkeypatch.setattr(clib.shutil, "which", lambda name: None)
    monkeypatch.delenv("CONDA_PREFIX", raising=False)
    monkeypatch.setattr(clib.os.path, "isfile", lambda path: False)
    with pytest.raises(clib.CBuildError, match="cholmod.h.*libsuitesparse-dev"):
        clib.cholmod_include()


@pytest.mark.slow
def test_commands_run_without_the_c_helpers(tmp_path):
    """``solve`` and a short ``optimize`` work with the C build disabled, on the petsc
    backend, with one warning about it."""
    script = (
        "import sys\n"
        "from dea_fenicsx.app.cli import main\n"
        f"case = {str(SMALL_CASE1)!r}\n"
        f"out = {str(tmp_path)!r}\n"
        "assert main(['solve', case, '--json', out + '/solve.json']) == 0\n"
        "assert main(['optimize', case, '--out', out + '/opt', '--max-iter', '2',\n"
        "             '--no-report', '--no-verify']) == 0\n"
    )
    env = {**os.environ, clib.DISABLE_ENV: "1"}
    done = subprocess.run(
        [sys.executable, "-c", script], env=env, capture_output=True, text=True, cwd=ROOT
    )
    assert done.returncode == 0, done.stderr
    assert done.stderr.count("the C helpers cannot be built") == 1, done.stderr
    record = json.loads((tmp_path / "solve.json").read_text())
    assert record["objective_mm"] > 3.0
    assert (tmp_path / "opt" / "levelset.npz").is_file()
