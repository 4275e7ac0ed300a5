"""The viscoelastic membrane stepped in time: the framed full electrode against the
homogeneous update and the ODE of test_visco_reference, and the limit of zero moduli."""

import dataclasses

import numpy as np
import pytest
from mpi4py import MPI
from test_visco_reference import (
    BRANCHES,
    E_MAX,
    EQ,
    KAPPA,
    LP,
    RAMP,
    T_END,
    FormsUpdate,
    _error,
    _forms_history,
    _reference,
)

from dea_fenicsx import config, forms
from dea_fenicsx.config.history import VoltageHistory, time_grid
from dea_fenicsx.meshes import MembraneMeshParams, square_membrane
from dea_fenicsx.state import MembraneState
from dea_fenicsx.state.timestep import march

H = 1e-3
TIMES = (0.5, 1.0, 2.0, 4.0)
RAMP_HISTORY = VoltageHistory("ramp", E_MAX * H / 1e3, rise=RAMP)


def _cfg(branches, n=4, degree=1, **material):
    raw = {
        "name": "visco",
        "membrane": {"prestretch": LP, "thickness_mm": H * 1e3},
        "material": material
        or {
            "model": EQ["model"],
            "shear_modulus_kPa": EQ["mu"] / 1e3,
            "gent_jm": EQ["jm"],
            "bulk_modulus_kPa": KAPPA / 1e3,
        },
        "loading": {"voltage_kV": 10.0},
        "targets": [{"point_mm": [10.0, 5.0], "direction": [1.0, 0.0]}],
        "mesh": {"n": n, "degree": degree},
        "solver": {"petsc": {"snes_rtol": 1e-14, "snes_atol": 1e-13}},
    }
    return dataclasses.replace(config.from_dict(raw), branches=tuple(branches))


def _state(cfg):
    data = square_membrane(
        MPI.COMM_WORLD, MembraneMeshParams(n=cfg.mesh_n, structured=True, diagonal="crossed")
    )
    st = MembraneState(cfg, data)
    st.set_design_values(np.full_like(st.design.x.array, 1.0))  # chi = 1: a full electrode
    return st


def _homogeneous(st):
    """(lambda3, a_1, b_1, ...) of the FE state, checked to be the same in every cell."""
    lam3 = st.w.x.array[st.L_to_W]
    qs = [q.x.array.reshape(-1, 4) for q in st.fields.viscous.q]
    for arr in [lam3, *qs]:
        assert np.ptp(arr, axis=0).max() <= 1e-12 * np.abs(arr).max()
    return np.concatenate([[lam3[0]], *[[q[0, 0], q[0, 3]] for q in qs]])


def _fe_history(steps, branches=BRANCHES, degree=1):
    st = _state(_cfg(branches, degree=degree))
    out = {}

    def keep(t):
        if round(t, 12) in TIMES:
            out[round(t, 12)] = _homogeneous(st)

    response = march(st, RAMP_HISTORY, time_grid(T_END, T_END / steps), on_step=keep)
    return out, response, st


@pytest.fixture(scope="module")
def reference():
    l3_0, y0, ref = _reference(TIMES)
    state0 = np.concatenate([[l3_0], *[[a, 0.0, a, b] for a, b in y0.reshape(-1, 2)]])
    return np.concatenate([[l3_0], y0]), ref, state0


@pytest.mark.mpi
def test_fe_time_response_is_the_homogeneous_update_and_follows_the_ode(reference):
    start, ref, state0 = reference
    update = FormsUpdate(BRANCHES)
    errors = []
    for steps in (40, 80):
        fe, response, _ = _fe_history(steps)
        homogeneous = _forms_history(update, state0, steps, TIMES)
        # the same discrete backward-Euler step, by the FE state and by one point
        for t in TIMES:
            np.testing.assert_allclose(fe[t], homogeneous[t], rtol=1e-9, atol=0)
        errors.append(_error(fe, ref, start))
        assert max(response.iterations) > 1  # the fixed point did iterate
    rate = np.log2(errors[0] / errors[1])
    assert 0.95 < rate < 1.05, (errors, rate)


@pytest.mark.mpi
def test_zero_moduli_step_like_todays_hyperelastic_solve_exactly():
    branches = [forms.Branch("neo-hookean", 0.0, 0.5), forms.Branch("gent", 0.0, 5.0, 30.0)]
    visco = _state(_cfg(branches))
    response = march(visco, RAMP_HISTORY, time_grid(2.0, 0.25))
    elastic = _state(_cfg(()))
    elastic.solve_prestretch()
    for t, voltage, disp in zip(response.times[1:], response.voltages[1:],
                                response.displacements[1:], strict=True):  # fmt: skip
        elastic.path.solve_at(voltage)
        assert np.array_equal(elastic.directional_displacements(), disp), t
    assert np.array_equal(elastic.w.x.array, visco.w.x.array)
    assert response.voltages[-1] == pytest.approx(1e4)


def test_march_refuses_a_hyperelastic_state_and_bad_times():
    st = _state(_cfg(()))
    with pytest.raises(ValueError, match="viscoelastic"):
        march(st, RAMP_HISTORY, [1.0])
    visco = _state(_cfg(BRANCHES[:1]))
    with pytest.raises(ValueError, match="increase"):
        march(visco, RAMP_HISTORY, [1.0, 0.5])


@pytest.mark.mpi
def test_long_time_response_is_the_equilibrium_branch_alone():
    """A held step, steps growing to 1e6 s: the hyperelastic solve without the branches."""
    visco = _state(_cfg(BRANCHES))
    # a half electrode, so that the targets move (not a homogeneous state)
    X = visco.Q.tabulate_dof_coordinates()[:, 0]
    visco.set_design_values(-X)
    step = VoltageHistory("step", 6.0)
    response = march(visco, step, np.cumsum(10.0 ** np.arange(-1, 7)))
    elastic = _state(_cfg(()))
    elastic.set_design_values(-X)
    elastic.solve(6e3)
    expected = elastic.directional_displacements()
    assert abs(expected[0]) > 1e-4  # 0.1 mm and more
    np.testing.assert_allclose(response.displacements[-1], expected, rtol=1e-6)
    # and the instantaneous response is stiffer: the branches carry load at first
    assert abs(response.displacements[1][0]) < 0.9 * abs(expected[0])


def test_a_large_voltage_jump_is_reached_by_halved_steps_within_the_time_step():
    """With SNES allowed 5 iterations the direct 0 -> 10 kV solve fails; the halved steps
    reach it, the same answer as with 50 iterations."""
    results = []
    for max_it in (5, 50):
        cfg = _cfg(BRANCHES[:1])
        petsc = {**cfg.petsc_options, "snes_max_it": max_it}
        st = _state(dataclasses.replace(cfg, petsc_options=petsc))
        X = st.Q.tabulate_dof_coordinates()[:, 0]
        st.set_design_values(-X)
        response = march(st, VoltageHistory("step", 10.0), [0.1, 0.2])
        results.append(np.array(response.displacements))
    np.testing.assert_allclose(results[0], results[1], rtol=1e-8)


def test_quadrature_space_internal_variables_step_like_the_homogeneous_update(reference):
    """Degree 2: C_v in a quadrature space at the forms' 6th-degree points (not DG0)."""
    _, _, state0 = reference
    fe, _, st = _fe_history(40, degree=2)
    assert st.fields.viscous.space.ufl_element().family() == "Quadrature"
    homogeneous = _forms_history(FormsUpdate(BRANCHES), state0, 40, TIMES)
    for t in TIMES:
        np.testing.assert_allclose(fe[t], homogeneous[t], rtol=1e-9, atol=0)


@pytest.mark.mpi
def test_anderson_mixing_reaches_the_same_steps_in_fewer_iterations(monkeypatch):
    """The fixed point of each time step, mixed or plain: the same response (to the
    fixed-point tolerance), fewer iterations mixed."""
    from dea_fenicsx.state import timestep

    def run():
        st = _state(_cfg(BRANCHES))
        st.set_design_values(-st.Q.tabulate_dof_coordinates()[:, 0])  # a half electrode
        return march(st, RAMP_HISTORY, time_grid(2.0, 0.25))

    mixed = run()
    monkeypatch.setattr(timestep, "ANDERSON_MEMORY", 0)
    plain = run()
    np.testing.assert_allclose(mixed.displacements, plain.displacements, rtol=1e-8, atol=1e-13)
    assert sum(mixed.iterations) < 0.85 * sum(plain.iterations), (
        mixed.iterations,
        plain.iterations,
    )
