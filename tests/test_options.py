"""Solver settings (issue 17): PETSc checks the PETSc options (no list of names in the
package), the state's own strategies are typed ``[solver]`` keys.

PETSc refuses a bad value at validation (a scratch SNES reads the options); the options
PETSc never read are reported once the state has set its solvers up and factorised the
first tangent, with a did-you-mean among the names PETSc lists (its ``-help``).
"""

import logging

import numpy as np
import pytest
from conftest import Told
from mpi4py import MPI

from dea_fenicsx import config
from dea_fenicsx.app.cli import main
from dea_fenicsx.config import petsc
from dea_fenicsx.meshes import MembraneMeshParams, square_membrane
from dea_fenicsx.state import MembraneState

CFG = config.replace(config.load("case1"), mesh_n=4)


def _solve(petsc_options: dict | None = None, **changes):
    """A state of ``CFG`` with these options, solved through its prestretch."""
    cfg = config.replace(CFG, petsc_options={**CFG.petsc_options, **(petsc_options or {})})
    cfg = config.replace(cfg, **changes) if changes else cfg
    data = square_membrane(MPI.COMM_WORLD, MembraneMeshParams(n=cfg.mesh_n, structured=True))
    state = MembraneState(cfg, data)
    state.solve_prestretch()
    return state


@pytest.mark.mpi
def test_a_misspelt_option_is_reported_with_the_name_petsc_knows():
    with pytest.raises(config.ConfigError) as info:
        _solve({"snes_rtoll": 1e-9})
    message = str(info.value)
    assert "PETSc did not use config key 'solver.petsc.snes_rtoll' = 1e-09" in message
    assert "did you mean 'snes_rtol'?" in message
    # a sub-solver's option: the name after its prefix is compared
    with pytest.raises(config.ConfigError, match="did you mean 'npc_snes_linesearch_type'"):
        _solve({"npc_snes_linesarch_type": "bt"})


@pytest.mark.mpi
def test_an_option_of_another_solver_type_is_reported():
    """``snes_qn_m`` is PETSc's, but Newton (the configured type) never reads it."""
    with pytest.raises(config.ConfigError) as info:
        _solve({"snes_qn_m": 5})
    message = str(info.value)
    assert "'solver.petsc.snes_qn_m' = 5" in message
    assert "not read by the solvers configured (misspelt, or an option of another" in message
    # the options of the direct solvers PETSc has are known as such (CHOLMOD's, while
    # MUMPS factorises)
    from petsc4py import PETSc

    if PETSc.Sys.hasExternalPackage("suitesparse"):
        with pytest.raises(config.ConfigError, match="an option of PETSc, but not of the"):
            _solve(
                {"pc_type": "lu", "pc_factor_mat_solver_type": "mumps", "mat_cholmod_nmethods": 2}
            )
    # with its type it is read, and the solve runs
    assert _solve({"snes_type": "newtonls", "snes_rtol": 1e-9}).w_pre is not None


@pytest.mark.mpi
def test_options_read_during_a_solve_are_reported_as_such():
    with pytest.raises(config.ConfigError, match=r"such as \*_view and \*_converged_reason"):
        _solve({"snes_view": ""})


@pytest.mark.mpi
def test_a_value_refused_at_the_factorisation_names_the_option():
    """PETSc reads ``pc_factor_mat_solver_type`` at set-up but refuses the name only when
    it factorises: the state finds which option PETSc refuses."""
    config.replace(CFG, petsc_options={"pc_factor_mat_solver_type": "nonsense"})  # accepted
    with pytest.raises(config.ConfigError) as info:
        _solve({"pc_factor_mat_solver_type": "nonsense"})
    message = str(info.value)
    assert "config key 'solver.petsc.pc_factor_mat_solver_type' = 'nonsense'" in message
    assert "PETSc refused it: Could not locate solver type nonsense" in message


@pytest.mark.mpi
def test_used_options_pass_and_the_database_is_restored():
    from petsc4py import PETSc

    before = PETSc.Options().getAll()
    options = {"snes_rtol": 1e-11, "snes_linesearch_type": "bt", "ksp_type": "preonly"}
    state = _solve(options)
    assert state.snes.getTolerances()[0] == 1e-11
    assert PETSc.Options().getAll() == before


@pytest.mark.fast_path
def test_factor_options_read_at_the_factorisation_count_as_used():
    """CHOLMOD's options are read by the condensed solve's inner solver at its first
    factorisation, after the state set its solvers up (one rank: the serial default)."""
    if MPI.COMM_WORLD.size > 1:
        pytest.skip("the serial condensed solver")
    _solve({"mat_cholmod_nmethods": 1})
    _solve({"pc_type": "cholesky", "pc_factor_mat_solver_type": "mumps", "mat_mumps_icntl_14": 50})


@pytest.mark.mpi
@pytest.mark.parametrize("degree, petsc_options", [(2, {}), (1, {"pc_type": "lu"})])
def test_factor_options_reach_the_factor_of_the_whole_tangent(degree, petsc_options):
    """Without the condensation (degree 2, or a solver of the whole tangent) the factor's
    options are read at the first factorisation too (they were silently dropped before
    issue 17: the audit found it)."""
    from petsc4py import PETSc

    if not PETSc.Sys.hasExternalPackage("mumps"):
        pytest.skip("MUMPS")
    options = {**petsc_options, "pc_factor_mat_solver_type": "mumps", "mat_mumps_icntl_14": 50}
    strategies = {**CFG.strategies, "condense": False}
    state = _solve(options, degree=degree, strategies=strategies)
    assert state.snes.getKSP().getPC().getFactorMatrix().getMumpsIcntl(14) == 50


def test_petsc_lists_the_names_of_its_options(capfd):
    """The did-you-mean candidates come from PETSc's ``-help``, captured whether PETSc
    writes to file descriptor 1 or through Python's ``sys.stdout``."""
    from petsc4py import PETSc

    names = petsc.help_names({"snes_type": "newtonls", "snes_linesearch_type": "cp"})
    for name in ("snes_rtol", "snes_max_it", "snes_linesearch_type", "ksp_type", "pc_type"):
        assert name in names
    if PETSc.Sys.hasExternalPackage("mumps"):
        assert "mat_mumps_icntl_14" in petsc.help_names()
    if PETSc.Sys.hasExternalPackage("suitesparse"):
        assert "mat_cholmod_nmethods" in petsc.help_names()
    out, _ = capfd.readouterr()
    assert "snes_rtol" not in out  # nothing leaks to the terminal
    assert petsc.did_you_mean("fieldsplit_u_pc_typ", names) == "fieldsplit_u_pc_type"
    assert petsc.did_you_mean("nothing_like_it", names) is None


# -- the state's strategies: typed [solver] keys ------------------------------------------
def test_strategies_are_typed_solver_keys_read_by_the_state():
    cfg = config.load("case1", overrides={"solver.warm_anderson": 0, "solver.lag_rtol": 0.0})
    assert cfg.strategies["warm_anderson"] == 0 and cfg.strategies["lag_rtol"] == 0.0
    assert cfg.petsc_options == {}
    with pytest.raises(config.ConfigError, match=r"'solver.adjoint_reuse_rtol' = 1.5: must lie"):
        config.load("case1", overrides={"solver.adjoint_reuse_rtol": 1.5})
    with pytest.raises(config.ConfigError, match=r"'solver.warm_anderson' = 101: must lie in \["):
        config.replace(cfg, strategies={**cfg.strategies, "warm_anderson": 101})
    with pytest.raises(config.ConfigError, match="did you mean 'predictor'"):
        config.replace(cfg, strategies={**cfg.strategies, "predicter": True})
    state = _solve(strategies={**CFG.strategies, "predictor": False, "lag_rtol": 0.0})
    assert state.solver.option("predictor") is False and state.solver.option("lag_rtol") == 0.0


def test_old_names_in_the_petsc_table_move_to_the_solver_keys():
    # a handler of its own: the command line's logging set-up (other tests) may stop the
    # package's records from reaching the root logger
    logger, records = logging.getLogger("dea_fenicsx.config.petsc"), Told()
    logger.addHandler(records)
    try:
        cfg = config.load("case1", overrides={"solver.petsc": {"warm_atol": "1e-10"}})
    finally:
        logger.removeHandler(records)
    assert cfg.strategies["warm_atol"] == 1e-10 and "warm_atol" not in cfg.petsc_options
    assert "deprecated" in records.text and "--solver warm_atol" in records.text
    # read from the file here: not told as if typed as --petsc
    assert "solver.petsc.warm_atol (or --petsc warm_atol=...) is deprecated" in records.text
    with pytest.raises(config.ConfigError, match="'solver.petsc.warm_full_steps' = 'often'"):
        config.load("case1", overrides={"solver.petsc": {"warm_full_steps": "often"}})
    # a run folder's config.json from before the [solver] keys
    from dea_fenicsx.app.report import config_from_dict, config_to_dict

    raw = config_to_dict(CFG)
    del raw["strategies"]
    raw["petsc_options"] = {"lag_rtol": 0.0, "snes_rtol": 1e-9}
    old = config_from_dict(raw)
    assert old.strategies["lag_rtol"] == 0.0 and old.petsc_options == {"snes_rtol": 1e-9}


def test_solver_flag_sets_the_strategies(capsys):
    args = ["solve", "case1", "--mesh", "4", "--json"]
    assert main([*args, "--solver", "warm_anderson=-1"]) == 2
    err = capsys.readouterr().err
    assert "'--solver warm_anderson' = -1: must lie in [0, 100]" in err
    assert main([*args, "--solver", "warm_anderzon=3"]) == 2
    assert "did you mean 'warm_anderson'" in capsys.readouterr().err
    assert main([*args, "--solver", "predictor=false", "condense=0"]) == 0
    capsys.readouterr()


def test_bench_takes_petsc_and_solver_options(capsys):
    args = ["bench", "--mesh", "4", "--iterations", "1", "--warmup", "0"]
    assert main([*args, "--petsc", "snes_rtol=1e-11", "--solver", "warm_anderson=0"]) == 0
    import json

    record = json.loads(capsys.readouterr().out)
    assert record["petsc_options"]["snes_rtol"] == "1e-11"
    assert record["solver"]["warm_anderson"] == 0
    assert np.isfinite(record["meshes"][0]["median_s"])
