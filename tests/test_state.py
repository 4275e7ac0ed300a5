"""The SNES state solver against closed-form membrane results, and its failure handling."""

import numpy as np
import pytest
from conftest import loaded_state
from mpi4py import MPI
from scipy.optimize import brentq

from dea_fenicsx import config
from dea_fenicsx.linalg import schur
from dea_fenicsx.meshes import MembraneMeshParams, square_membrane
from dea_fenicsx.state import MembraneState, SolverDivergedError

MU, EPS, H = 45e3, 4.0e-11, 1e-3


def _cfg(**changes):
    raw = {
        "name": "test",
        "membrane": {"prestretch": changes.pop("prestretch", 3.0)},
        "material": {"bulk_modulus_kPa": changes.pop("kappa_kPa", 2350.0)},
        "loading": {"voltage_kV": changes.pop("voltage_kV", 6.0), "voltage_steps": 4},
        "targets": [{"point_mm": [10.0, 0.0], "direction": [1.0, 0.0]}],
        "mesh": {"n": changes.pop("n", 8)},
        "solver": {"petsc": {"snes_rtol": 1e-12, "snes_atol": 1e-12}},
    }
    return config.from_dict(raw)


def _fully_electroded(cfg, support):
    data = square_membrane(
        MPI.COMM_WORLD, MembraneMeshParams(n=cfg.mesh_n, structured=True, diagonal="crossed")
    )
    st = MembraneState(cfg, data, support=support)
    st.set_design_values(np.full_like(st.design.x.array, 1.0))  # phi = 1 m: chi = 1 everywhere
    return st


def zhao_suo_stretch(e: float) -> float:
    """Stable-branch root of e^2 = lambda^-2 - lambda^-8 (ideal neo-Hookean, free membrane)."""
    return brentq(lambda lam: lam**-2 - lam**-8 - e**2, 1.0, 2 ** (1 / 3))


@pytest.mark.mpi
def test_free_membrane_reproduces_zhao_suo_curve():
    cfg = _cfg(prestretch=1.0, kappa_kPa=45e4, n=4)  # kappa = 1e4 mu: near incompressible
    st = _fully_electroded(cfg, "free")
    st.solve_prestretch()
    for e in [0.3, 0.5, 0.6, 0.65]:
        voltage = e * H / np.sqrt(EPS / MU)
        st.solve(voltage)
        stretch = 1 + st.target_displacements()[0, 0] / 0.01
        expected = zhao_suo_stretch(e)
        assert stretch > 1.0
        assert abs(stretch - expected) / (expected - 1) < 0.005, (e, stretch, expected)


def plane_stress_lambda3(lp, kappa, E):
    """Thickness stretch from s33 = 0 of eq. (24) for F = diag(lp, lp, lambda3)."""

    def s33(l3):
        J = lp * lp * l3
        I1bar = (2 * lp**2 + l3**2) / J ** (2 / 3)
        mech = MU * (l3 / J ** (2 / 3) - I1bar / (3 * l3)) + kappa * J * (J - 1) / l3
        return mech - 0.5 * EPS * J * E**2 / l3**2 * (1 / l3 - 2 / l3)

    return brentq(s33, 0.01, 1.0)


@pytest.mark.mpi
def test_framed_full_electrode_keeps_in_plane_state_and_matches_plane_stress():
    cfg = _cfg(n=4)
    st = _fully_electroded(cfg, "frame")
    st.solve_prestretch()
    lam3_pre = st.w.x.array[st.L_to_W]
    np.testing.assert_allclose(lam3_pre, plane_stress_lambda3(3.0, 2.35e6, 0.0), rtol=1e-9)
    for kv in [2.0, 6.0, 8.0]:
        st.solve(kv * 1e3)
        u = st.w.x.array[st.V_to_W].reshape(-1, 2)
        X = st.V.tabulate_dof_coordinates()[:, :2]
        np.testing.assert_allclose(u, 2.0 * X, atol=1e-12)
        np.testing.assert_allclose(np.abs(st.target_displacements()), 0.0, atol=1e-12)
        lam3 = st.w.x.array[st.L_to_W]
        expected = plane_stress_lambda3(3.0, 2.35e6, kv * 1e3 / H)
        np.testing.assert_allclose(lam3, expected, rtol=1e-9)
        assert expected < lam3_pre[0]  # the field thins the membrane


@pytest.mark.mpi
def test_divergence_names_voltage_and_keeps_last_converged_state():
    cfg = config.replace(_cfg(prestretch=1.0, kappa_kPa=45e4, n=4), max_halvings=3)
    st = _fully_electroded(cfg, "free")
    # beyond the Zhao-Suo peak (e_max = 0.687) there is no equilibrium
    beyond = 0.9 * H / np.sqrt(EPS / MU)
    with pytest.raises(SolverDivergedError, match=r"kV \(DIVERGED_") as info:
        st.solve(beyond)
    err = info.value
    assert 0 < err.voltage_reached < beyond and err.voltage_tried > err.voltage_reached
    assert np.all(np.isfinite(st.w.x.array))
    # the kept state is the converged one at the voltage reached
    kept = st.target_displacements().copy()
    st.solve(err.voltage_reached, warm=False)
    np.testing.assert_allclose(st.target_displacements(), kept, rtol=1e-8)


@pytest.mark.mpi
def test_point_values_are_exact_off_vertices():
    """At a point inside a cell the point functional is the P1 interpolant."""
    cfg = config.from_dict(
        {
            "name": "t",
            "targets": [{"point_mm": [1.3, -2.7], "direction": [0.0, 1.0]}],
            "mesh": {"n": 8},
        }
    )
    data = square_membrane(MPI.COMM_WORLD, MembraneMeshParams(n=8, structured=True))
    st = MembraneState(cfg, data)
    st.u_frame.interpolate(lambda X: np.vstack([X[0] ** 2 + 3 * X[1], 2 * X[0] - X[1]]))
    st.w.x.array[st.V_to_W] = st.u_frame.x.array
    value = st.targets.values(st.w.x.array)[0]
    x, y = 1.3e-3, -2.7e-3
    # linear part exact; the quadratic part is interpolated: bounded by h^2
    assert abs(value[1] - (2 * x - y)) < 1e-14
    assert abs(value[0] - (x**2 + 3 * y)) < (0.04 / 8) ** 2


@pytest.mark.mpi
def test_point_within_round_off_of_a_vertex_is_found():
    """DOLFINx 0.5 misses (0, 1.19e-10 m) on this mesh (found by the hypothesis test): the
    nearest touching cell takes it, and the value is the vertex value to round-off."""
    cfg = config.from_dict(
        {
            "name": "t",
            "membrane": {"side_mm": 20.0, "prestretch": 1.0},
            "targets": [{"point_mm": [0.0, 1.192092896e-07], "direction": [0.0, 1.0]}],
            "mesh": {"n": 4},
        }
    )
    data = square_membrane(
        MPI.COMM_WORLD, MembraneMeshParams(length=0.02, n=4, structured=True, diagonal="crossed")
    )
    st = MembraneState(cfg, data)
    st.u_frame.interpolate(lambda X: np.vstack([1.0 + X[0], 2.0 - X[1]]))
    st.w.x.array[st.V_to_W] = st.u_frame.x.array
    value = st.targets.values(st.w.x.array)[0]
    assert value == pytest.approx([1.0, 2.0 - 1.192092896e-10], abs=1e-14)


REDUNDANT_CHOLMOD = {
    "pc_type": "redundant",
    "redundant_pc_type": "cholesky",
    "redundant_pc_factor_mat_solver_type": "cholmod",
}


@pytest.mark.fast_path
@pytest.mark.mpi
@pytest.mark.parametrize("redundant", [False, True], ids=["cholmod", "redundant-cholmod"])
def test_indefinite_tangent_falls_back_from_cholmod_to_mumps(redundant):
    """CHOLMOD refuses an indefinite condensed tangent; that factorisation is MUMPS LDL^T's
    and the solve is still exact; the next positive definite tangent is CHOLMOD's again.
    The same when CHOLMOD is the inner solver of ``pc_type redundant``, and on several
    ranks with CHOLMOD in each subdomain (``schur.SubdomainCholesky``)."""
    from petsc4py import PETSc

    # large enough for CHOLMOD's supernodal LL^T (its simplicial LDL^T takes some indefinite
    # matrices without complaint)
    cfg = _cfg(n=40)
    if redundant:
        cfg = config.replace(cfg, petsc_options={**cfg.petsc_options, **REDUNDANT_CHOLMOD})
    st = _fully_electroded(cfg, "frame")
    st.solve_prestretch()
    cpc = st.condensed
    assert cpc.refuses_indefinite
    ksp = st.snes.getKSP()
    K = st.A.duplicate(copy=True)
    shift = K.getDiagonal()
    shift.scale(-3.0)  # K - 3 diag(K): indefinite, still symmetric
    K.setDiagonal(shift, addv=PETSc.InsertMode.ADD_VALUES)
    b = K.createVecLeft()
    b.setArray(np.random.default_rng(1).standard_normal(b.getLocalSize()))
    x = b.duplicate()
    for matrix, fallback, fallbacks in ((K, True, 1), (st.A, False, 1)):
        ksp.setOperators(matrix)
        ksp.solve(b, x)
        assert (cpc.active is cpc.fallback) == fallback
        assert cpc.fallbacks == fallbacks
        if fallback:
            assert cpc.active.getPC().getFactorSolverType() == "mumps"
        elif not redundant and MPI.COMM_WORLD.size == 1:
            assert cpc.active.getPC().getFactorSolverType() == "cholmod"
        elif not redundant:  # several ranks: CHOLMOD in every subdomain (schur)
            assert cpc.active.getPC().getPythonType() == schur.PYTHON_TYPE
        r = b.duplicate()
        matrix.mult(x, r)
        r.axpy(-1.0, b)
        assert r.norm() <= 1e-8 * b.norm()
    assert cpc._same_pattern  # exact with the subtraction on the value arrays (P1/DG0)


@pytest.mark.fast_path
def test_factor_options_reach_the_factorisation():
    """Options of the factor (``mat_mumps_*``, ``mat_cholmod_*``) are read when the factor is
    created, at the first factorisation, after the state has restored the options database:
    a configured MUMPS control still holds there, and the database is left as it was."""
    from petsc4py import PETSc

    cfg = _cfg()
    petsc = {
        **cfg.petsc_options,
        "pc_type": "cholesky",
        "pc_factor_mat_solver_type": "mumps",
        "mat_mumps_icntl_14": 77,  # working-space increase (%): harmless, and readable
    }
    st = _fully_electroded(config.replace(cfg, petsc_options=petsc), "frame")
    assert not PETSc.Options().hasName(cfg.petsc_prefix + "mat_mumps_icntl_14")
    st.solve_prestretch()
    factor = st.condensed.active.getPC().getFactorMatrix()
    assert factor.getMumpsIcntl(14) == 77
    assert not PETSc.Options().hasName(cfg.petsc_prefix + "mat_mumps_icntl_14")


@pytest.mark.fast_path
@pytest.mark.mpi
def test_inner_solver_options_reach_the_inner_solver(tmp_path):
    """``pc_type redundant`` sets its inner KSP up at the first factorisation, after the
    state has restored the options database: the inner solver is still the configured one
    (before, PETSc's own LU, 20 x slower at 160 x 160, took its place)."""
    from petsc4py import PETSc

    cfg = _cfg()
    petsc = {
        **cfg.petsc_options,
        **REDUNDANT_CHOLMOD,
        "redundant_pc_factor_mat_solver_type": "mumps",
    }
    st = _fully_electroded(config.replace(cfg, petsc_options=petsc), "frame")
    st.solve_prestretch()
    comm = MPI.COMM_WORLD
    path = comm.bcast(str(tmp_path / "pc.txt"))  # the view of rank 0's inner solver
    viewer = PETSc.Viewer().createASCII(path, comm=comm)
    st.condensed.ksp.getPC().view(viewer)
    viewer.destroy()
    comm.barrier()
    with open(path) as f:
        text = f.read()
    assert "type: redundant" in text
    assert "type: cholesky" in text  # PETSc's default inner solver would be LU
    assert "package used to perform factorization: mumps" in text
    assert not PETSc.Options().hasName(cfg.petsc_prefix + "redundant_pc_type")


@pytest.mark.mpi
@pytest.mark.parametrize("anderson", [5, 1])
def test_accelerated_chord_solve_matches_newton(anderson):
    """A warm solve by one factorisation and Anderson-accelerated chord steps reaches the
    state of the Newton solve (same residual tolerance) for a new design, with one tangent
    factorisation for a small design change."""
    from dea_fenicsx.optim.analysis import Problem

    results = {}
    for memory in (anderson, 0):
        cfg = config.load("case1")
        strategies = {**cfg.strategies, "warm_anderson": memory}
        cfg = config.replace(cfg, mesh_n=16, strategies=strategies)
        problem = Problem.build(cfg)
        st = problem.state
        phi = problem.intuitive()
        problem.solve(phi)
        # a new design: the electrode edge moved by 0.3 mm, unevenly along it
        problem.set_levelset(phi + 3e-4 * (1 + 0.5 * np.sin(300 * problem.grid.Y)))
        before = st.jacobian_assemblies
        info = st.solve()
        results[memory] = (st.objective(), st.jacobian_assemblies - before, info)
        r = st.b.copy()
        st.solver.assemble_residual(None, st.w.vector, r)
        assert r.norm() <= st.warm_snes.getTolerances()[1]
    j_acc, fact_acc, info_acc = results[anderson]
    j_newton, fact_newton, _ = results[0]
    assert j_acc == pytest.approx(j_newton, rel=1e-7)
    assert fact_acc == 1
    assert info_acc.snes_iterations >= 2  # the Newton step plus chord steps


def test_chord_first_rule():
    """Chord steps first only where the predictor's rate reaches the tolerance in
    ``CHORD_FIRST_STEPS`` steps: not after a large design change, nor without a predictor."""
    from dea_fenicsx.state.anderson import CHORD_FIRST_STEPS, chord_first

    atol = 1e-7
    assert chord_first(1e-4, 1e-6, atol)  # 1e-6 * 1e-2^3 = 1e-12
    assert not chord_first(1.0, 0.1, atol)  # a large change: 0.1 * 0.1^3 = 1e-4
    assert not chord_first(np.inf, 1e-9, atol)  # no predictor step
    assert not chord_first(1e-6, 2e-6, atol)  # the predictor made it worse
    rate = (atol / 1e-5) ** (1 / CHORD_FIRST_STEPS)  # 1e-5 * rate^steps = atol
    assert chord_first(1e-5 / (0.99 * rate), 1e-5, atol)
    assert not chord_first(1e-5 / (1.01 * rate), 1e-5, atol)


@pytest.mark.mpi
def test_small_design_change_solved_on_the_predictors_factorisation():
    """A design change small enough for the predictor's rate (``chord_first``) is solved by
    chord steps on the factorisation already there, without a Newton step, to the state of
    the Newton solve (same residual tolerance); a larger one still takes its Newton step."""
    from dea_fenicsx.optim.analysis import Problem

    def solve(memory, shift):
        cfg = config.load("case1")
        strategies = {**cfg.strategies, "warm_anderson": memory}
        problem = Problem.build(config.replace(cfg, mesh_n=16, strategies=strategies))
        st = problem.state
        phi = problem.intuitive()
        wave = 1 + 0.5 * np.sin(300 * problem.grid.Y)  # the edge moved unevenly along it
        problem.solve(phi)
        # a first small change: the factorisation is then that of a converged state's
        # neighbour, as in an optimisation (the ramp's last one is a step away)
        problem.solve(phi + 1e-6 * wave)
        problem.set_levelset(phi + shift * wave)
        before = st.jacobian_assemblies
        st.solve()
        return st.objective(), st.jacobian_assemblies - before

    j_small, fact_small = solve(5, 2e-6)  # 1 um further
    j_newton, _ = solve(0, 2e-6)
    assert fact_small == 0
    assert j_small == pytest.approx(j_newton, rel=1e-8)
    _, fact_large = solve(5, 3e-4)
    assert fact_large >= 1


@pytest.mark.mpi
def test_cold_ramp_by_warm_steps_matches_newton_ramp():
    """A cold solve's voltage ramp by warm steps (predictor, Newton step, accelerated chord
    steps; the last to the SNES's own atol) reaches the Newton ramp's state with half its
    factorisations or fewer."""
    from dea_fenicsx.optim.analysis import Problem

    results = {}
    for memory in (5, 0):
        cfg = config.load("case1")
        strategies = {**cfg.strategies, "warm_anderson": memory}
        problem = Problem.build(config.replace(cfg, mesh_n=16, strategies=strategies))
        st = problem.state
        phi = problem.intuitive()
        problem.solve(phi, warm=False)  # the prestretch solved once
        before = st.jacobian_assemblies
        problem.solve(phi, warm=False)
        results[memory] = (st.objective(), st.jacobian_assemblies - before)
        r = st.b.copy()
        st.solver.assemble_residual(None, st.w.vector, r)
        assert r.norm() <= st.snes.getTolerances()[1]
    (j_warm, fact_warm), (j_newton, fact_newton) = results[5], results[0]
    assert j_warm == pytest.approx(j_newton, rel=1e-8)
    assert 2 * fact_warm <= fact_newton


def test_options_database_restored_when_solver_creation_fails(monkeypatch):
    """A solver that PETSc refuses to create leaves no option behind for the next state."""
    from petsc4py import PETSc

    from dea_fenicsx.state.solvers import StateSolver

    def refuse(self, *args):
        raise PETSc.Error(56)

    monkeypatch.setattr(StateSolver, "_create_solvers", refuse)
    cfg = _cfg()
    before = PETSc.Options().getAll()
    with pytest.raises(PETSc.Error):
        _fully_electroded(cfg, "frame")
    assert PETSc.Options().getAll() == before


@pytest.mark.mpi
@pytest.mark.parametrize("cell_type", ["triangle", "quadrilateral"])
def test_one_point_state_forms_equal_the_quadrature_forms(cell_type):
    """On P1 triangles the state's energy, residual and tangent integrate the cell mean of
    chi with one point: equal to the forms with chi at the quadrature points to round-off,
    also after a design change. Quadrilaterals (F varies in a cell) keep the full rule."""
    import dolfinx.fem.petsc
    import ufl
    from dolfinx import fem
    from petsc4py import PETSc

    from dea_fenicsx import forms

    cfg = _cfg()
    data = square_membrane(
        MPI.COMM_WORLD,
        MembraneMeshParams(n=cfg.mesh_n, structured=True, diagonal="crossed", cell_type=cell_type),
    )
    st = MembraneState(cfg, data)
    assert (st.chi_cells is not None) == (cell_type == "triangle")
    st.solve()
    energy = forms.gibbs_energy(
        st.F, cfg.material, cfg.constants, cfg.permittivity, st.E, st.chi, cfg.thickness, st.dx
    )
    R = ufl.derivative(energy, st.w, ufl.TestFunction(st.W))
    K_full = ufl.derivative(R, st.w, ufl.TrialFunction(st.W))
    full = (fem.form(energy), fem.form(R), fem.form(K_full))
    rng = np.random.default_rng(7)
    X = st.design.function_space.tabulate_dof_coordinates()
    for phi in (1e-3 - np.hypot(X[:, 0], X[:, 1] - 2e-3), 3e-3 * rng.standard_normal(len(X))):
        st.set_design_values(phi)  # a disc, then a design with many small islands
        st.w.x.array[st.L_to_W] += 1e-3 * rng.standard_normal(st.L_to_W.size)
        energy_full = MPI.COMM_WORLD.allreduce(fem.assemble_scalar(full[0]), op=MPI.SUM)
        assert st.energy() == pytest.approx(energy_full, rel=1e-13)
        b = st.b.duplicate()
        st.solver.assemble_residual(None, st.w.vector, b)
        ref = b.duplicate()
        with ref.localForm() as local:
            local.set(0.0)
        dolfinx.fem.petsc.assemble_vector(ref, full[1])
        ref.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        dolfinx.fem.petsc.set_bc(ref, st.bcs, st.w.vector, -1.0)
        ref.axpy(-1.0, b)
        assert ref.norm() <= 1e-13 * b.norm()
        st.solver.assemble_jacobian(None, st.w.vector, st.A, st.A)
        K = dolfinx.fem.petsc.assemble_matrix(full[2], st.bcs)
        K.assemble()
        K.axpy(-1.0, st.A)
        assert K.norm() <= 1e-13 * st.A.norm()


@pytest.mark.fast_path
@pytest.mark.mpi
def test_tangent_matrix_equals_petsc_assembly():
    """``TangentMatrix`` holds the matrix of DOLFINx's PETSc assembly, and every reassembly
    shows in the PETSc matrix: on one rank (PETSc on DOLFINx's CSR arrays, filled by the
    C cell loop) exactly, on several (the loop's coordinate list) to round-off."""
    import dolfinx.fem.petsc

    from dea_fenicsx.linalg.tangent import TangentMatrix

    st = _fully_electroded(_cfg(), "frame")
    st.solve_prestretch()
    K = TangentMatrix(st.jacobian_form, st.comm)
    serial = MPI.COMM_WORLD.size == 1
    assert (K.csr is not None) == serial and (K.coo is not None) != serial
    rng = np.random.default_rng(3)
    for _ in range(2):  # a second state: the values change in place
        st.w.x.array[:] += 1e-4 * rng.standard_normal(st.w.x.array.size)
        K.assemble(st.bcs)
        ref = dolfinx.fem.petsc.assemble_matrix(st.jacobian_form, st.bcs)
        ref.assemble()
        ref.axpy(-1.0, K.mat)
        assert ref.norm() <= (0.0 if serial else 1e-15 * K.mat.norm())


@pytest.mark.fast_path
@pytest.mark.mpi
def test_condensation_on_the_arrays_equals_submatrices():
    """The condensation runs on the tangent's CSR arrays on one rank and cell by cell on its
    coordinate list on several: the blocks are those of PETSc's submatrix path bit for bit,
    the Schur complement to round-off (sums in another order)."""
    from petsc4py import PETSc

    from dea_fenicsx.linalg.condensation import (
        CondensedPC,
        _CellCondensation,
        _CondensationArrays,
    )

    st = _fully_electroded(_cfg(), "frame")
    st.solve_prestretch()
    cpc = st.condensed
    assert cpc._on_arrays
    kind = _CondensationArrays if MPI.COMM_WORLD.size == 1 else _CellCondensation
    assert isinstance(cpc._arrays, kind)
    ref = CondensedPC(st.comm, cpc.is_u, cpc.is_l, st.cfg.petsc_prefix)
    pc = PETSc.PC().create(st.comm)
    pc.setOperators(st.A, st.A)
    ref.setUp(pc)
    assert ref._on_arrays is False
    for mine, theirs in ((cpc.S, ref.S), (cpc.Kul, ref.Kul), (cpc.Klu, ref.Klu)):
        diff = theirs.duplicate(copy=True)
        diff.axpy(-1.0, mine, structure=PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
        exact = mine is not cpc.S
        assert diff.norm() <= (0.0 if exact else 1e-14 * theirs.norm()) and theirs.norm() > 0
    assert np.array_equal(cpc.dinv.getArray(), ref.dinv.getArray())


@pytest.mark.mpi
def test_linear_solve_equals_an_undecomposed_solve():
    """``K x = b`` by the state's linear solver (lambda3 condensed, the displacement Schur
    complement factorised; PETSc's ``PCFIELDSPLIT`` on the petsc backend) is MUMPS's LU
    solve of the whole tangent, to round-off."""
    from petsc4py import PETSc

    st = loaded_state("crossed", 6)
    b = st.A.createVecLeft()
    b.setArray(np.random.default_rng(6).standard_normal(b.getLocalSize()))
    x = b.duplicate()
    st.snes.getKSP().solve(b, x)
    r = b.duplicate()
    st.A.mult(x, r)
    r.axpy(-1.0, b)
    assert r.norm() <= 1e-11 * b.norm()
    plain = PETSc.KSP().create(st.comm)
    plain.setOperators(st.A)
    plain.setType("preonly")
    plain.getPC().setType("lu")
    plain.getPC().setFactorSolverType("mumps")
    y = b.duplicate()
    plain.solve(b, y)
    y.axpy(-1.0, x)
    assert y.norm() <= 1e-10 * x.norm()


@pytest.mark.fast_path
@pytest.mark.mpi
def test_default_petsc_options_follow_the_condense_switch():
    """The condensed solve's defaults (CHOLMOD on one rank, the subdomain Cholesky on
    several) apply when ``solver.condense`` is on and no linear solver is chosen; the old
    spelling ``solver.petsc.condense`` (``--petsc condense=...``) is moved to that key."""
    from dea_fenicsx.state import PARALLEL_SOLVER, SERIAL_SOLVER, default_petsc_options

    comm = MPI.COMM_WORLD
    solver = SERIAL_SOLVER if comm.size == 1 else PARALLEL_SOLVER
    cfg = config.load("case1")

    def pc_type(condense: bool, petsc: dict | None = None) -> str:
        strategies = {**cfg.strategies, "condense": condense}
        changed = config.replace(cfg, strategies=strategies, petsc_options=petsc or {})
        return default_petsc_options(comm, changed)["pc_type"]

    assert pc_type(True) == solver["pc_type"]
    assert pc_type(False) == "lu"
    assert pc_type(True, {"pc_type": "cholesky"}) == "lu"  # chosen: left alone
    old = config.replace(cfg, petsc_options={"condense": "false", "snes_rtol": 1e-9})
    assert old.strategies["condense"] is False and old.petsc_options == {"snes_rtol": 1e-9}
    assert default_petsc_options(comm, old)["pc_type"] == "lu"


@pytest.mark.fast_path
def test_cholmod_factorises_small_tangents_simplicially_to_the_same_state():
    """Below ``SIMPLICIAL_BELOW`` condensed unknowns one rank's CHOLMOD factorises
    simplicially (faster there), above it CHOLMOD chooses, and a config's choice wins; both
    factorisations give the same state to round-off."""
    from petsc4py import PETSc

    from dea_fenicsx.optim.analysis import Problem
    from dea_fenicsx.state import SIMPLICIAL_BELOW, default_petsc_options

    comm = MPI.COMM_WORLD
    cfg = config.load("case1")
    small = default_petsc_options(comm, cfg, unknowns=SIMPLICIAL_BELOW - 1)
    assert small["mat_cholmod_factor"] == "simplicial"
    assert "mat_cholmod_factor" not in default_petsc_options(comm, cfg, unknowns=SIMPLICIAL_BELOW)
    assert "mat_cholmod_factor" not in default_petsc_options(comm, cfg)
    objectives = {}
    # a config's mat_cholmod_factor that PETSc did not read would be refused (OptionsAudit)
    for factor in (None, "supernodal"):
        petsc = {} if factor is None else {"mat_cholmod_factor": factor}
        changed = config.replace(cfg, mesh_n=16, petsc_options=petsc)
        problem = Problem.build(changed)
        solver = problem.state.solver
        assert solver.petsc_defaults["mat_cholmod_factor"] == "simplicial"  # 16 x 16: small
        problem.solve(problem.intuitive())
        inner = solver.condensed.ksp.getPC()
        assert inner.getFactorSolverType() == "cholmod"
        assert not PETSc.Options().hasName(cfg.petsc_prefix + "mat_cholmod_factor")
        objectives[factor] = problem.state.objective()
    assert objectives["supernodal"] == pytest.approx(objectives[None], rel=1e-10)


def test_the_state_is_composed_of_one_part_per_concern():
    """No mixin: the state's solver, load path, fields and functionals are parts of their
    own classes, and the names the optimiser uses on the state read and write the part's."""
    from dea_fenicsx.state.continuation import LoadPath
    from dea_fenicsx.state.fields import StateFields
    from dea_fenicsx.state.functionals import StateFunctionals
    from dea_fenicsx.state.problem import PARTS
    from dea_fenicsx.state.solvers import StateSolver

    assert MembraneState.__mro__ == (MembraneState, object)
    st = _fully_electroded(_cfg(n=4), "frame")
    kinds = {"fields": StateFields, "solver": StateSolver, "path": LoadPath}
    kinds["functionals"] = StateFunctionals
    for part, kind in kinds.items():
        assert isinstance(getattr(st, part), kind)
        assert not any(isinstance(getattr(st, part), k) for k in set(kinds.values()) - {kind})
    for part, names in PARTS.items():
        for name in names.split():
            assert getattr(st, name) is getattr(getattr(st, part), name) or callable(
                getattr(st, name)
            ), name
    st.solve(3e3)
    assert st.voltage == st.path.voltage == 3e3
    st.voltage = 1e3  # as the load cases set it
    assert st.path.voltage == 1e3
    assert st.objective() == st.functionals.objective()
