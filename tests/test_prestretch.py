"""The frame's prestretch ``[lambda_x, lambda_y]``: x = diag(lambda_x, lambda_y) X on the
clamped square, against the closed form of the model (plane stress, tests/axisymmetric.py's
energy in principal stretches), the equibiaxial case as before, and its run-folder record."""

import json

import numpy as np
import pytest
from axisymmetric import Model
from mpi4py import MPI

from dea_fenicsx import config, geometry
from dea_fenicsx.app import report
from dea_fenicsx.meshes import MembraneMeshParams, square_membrane
from dea_fenicsx.optim.history import config_fingerprint
from dea_fenicsx.state import MembraneState

TARGETS = [{"point_mm": [10.0, 0.0], "direction": [1.0, 0.0]}]


_PETSC = {"petsc": {"snes_rtol": 1e-12, "snes_atol": 1e-12}}


def _raw(prestretch, **membrane) -> dict:
    return {
        "name": "t",
        "membrane": {"prestretch": prestretch, **membrane},
        "loading": {"voltage_steps": 4},
        "targets": TARGETS + [{"point_mm": [3.0, -7.0], "direction": [0.6, 0.8]}],
        "mesh": {"n": 6},
        "solver": _PETSC,
    }


def _cfg(prestretch, **membrane) -> config.Config:
    return config.from_dict(_raw(prestretch, **membrane))


def _state(cfg, full: bool) -> MembraneState:
    params = MembraneMeshParams(n=cfg.mesh_n, structured=True, diagonal="crossed")
    st = MembraneState(cfg, square_membrane(MPI.COMM_WORLD, params))
    if full:
        st.set_design_values(np.full_like(st.design.x.array, 1.0))  # chi = 1 everywhere
    else:  # the left half electroded: an inhomogeneous state
        X = st.design.function_space.tabulate_dof_coordinates()[:, 0]
        st.set_design_values(-X)
    return st


@pytest.mark.mpi
def test_full_electrode_under_an_anisotropic_frame_has_the_closed_form_thickness():
    lx, ly = 3.5, 2.5
    cfg = _cfg([lx, ly])
    assert cfg.stretches == (lx, ly)
    model = Model(
        mu=cfg.constants["mu"], kappa=cfg.constants["kappa"], permittivity=cfg.permittivity
    )
    st = _state(cfg, full=True)
    st.solve_prestretch()
    X = st.V.tabulate_dof_coordinates()[:, :2]
    previous = np.inf
    for kv in (0.0, 3.0, 6.0):
        st.solve(kv * 1e3)
        u = st.w.x.array[st.V_to_W].reshape(-1, 2)
        np.testing.assert_allclose(u, X * [lx - 1, ly - 1], rtol=0, atol=1e-12)
        lam3 = st.w.x.array[st.L_to_W]
        expected = model.plane_stress_l3(lx, ly, kv * 1e3 / cfg.thickness, 1.0)
        np.testing.assert_allclose(lam3, expected, rtol=1e-8, atol=0)
        assert expected < previous  # the field thins the membrane
        previous = expected


@pytest.mark.mpi
def test_equibiaxial_pair_gives_the_numbers_of_one_prestretch():
    one, pair = _cfg(3.0), _cfg([3.0, 3.0])
    assert pair == one and pair.is_default_membrane
    values = []
    for cfg in (one, pair):
        st = _state(cfg, full=False)
        st.solve()
        values.append((st.target_displacements(), st.w.x.array.copy()))
    assert np.max(np.abs(values[0][0])) > 1e-4  # the half electrode moves the targets
    np.testing.assert_allclose(values[1][0], values[0][0], rtol=1e-12, atol=0)
    np.testing.assert_allclose(values[1][1], values[0][1], rtol=1e-12, atol=1e-18)


def test_anisotropic_prestretch_is_recorded_in_the_run_folder():
    square = _cfg(3.0)
    assert "membrane" not in report.config_to_dict(square)  # the square's layout unchanged
    cfg = _cfg([3.5, 2.5])
    data = json.loads(json.dumps(report.config_to_dict(cfg), default=list))
    assert data["membrane"]["prestretch"] == [3.5, 2.5]
    back = report.config_from_dict(data)
    assert back.membrane == geometry.square(0.04, prestretch=[3.5, 2.5])
    assert config_fingerprint(back) == config_fingerprint(cfg)
    assert config_fingerprint(cfg) != config_fingerprint(_cfg([3.5, 3.5]))
    # today's square still follows a changed prestretch; a given description stays
    assert config.replace(square, prestretch=2.0).stretches == (2.0, 2.0)
    assert config.replace(cfg, voltage=1e3).stretches == (3.5, 2.5)
    data["membrane"]["prestretch"] = [3.5, 0.5]
    with pytest.raises(config.ConfigError, match="config.json: the membrane is not valid"):
        report.config_from_dict(data)


def _gent(prestretch) -> config.Config:
    material = {"model": "gent", "gent_jm": 12.0}
    raw = {"name": "t", "membrane": {"prestretch": prestretch}, "material": material}
    return config.from_dict({**raw, "targets": TARGETS})


def test_gent_lock_reads_both_stretches():
    # I1 - 3 = 12.96 + 2.25 + 1/29.16 - 3 = 12.24 > 12: the chains lock before the frame
    with pytest.raises(config.ConfigError, match=r"prestretch \[3.6, 1.5\]"):
        _gent([3.6, 1.5])
    # I1 - 3 = 9 + 2.25 + 1/20.25 - 3 = 8.30 < 12: accepted
    assert _gent([3.0, 1.5]).stretches == (3.0, 1.5)


@pytest.mark.mpi
def test_prestretch_map_under_an_anisotropic_frame():
    from dolfinx import fem

    from dea_fenicsx.app import mask
    from dea_fenicsx.app.post import point_values

    st = _state(_cfg([3.5, 2.5]), full=True)
    mapping = mask.prestretch_map(st)
    # the frame's map, not lambda_x X, inside and off the mesh
    x = mapping(np.array([[0.01, -0.005], [0.03, 0.025]]))
    np.testing.assert_allclose(x, [[0.035, -0.0125], [0.105, 0.0625]], rtol=1e-12)
    # which the solved state is
    st.solve_prestretch()
    u_pre = fem.Function(st.V)
    u_pre.x.array[:] = st.w_pre[st.V_to_W]
    X = np.array([[0.01, -0.005], [-0.013, 0.017]])
    solved = X + point_values(u_pre, X)[:, :2]
    np.testing.assert_allclose(solved, X * [3.5, 2.5], rtol=0, atol=1e-12)


@pytest.mark.mpi
def test_clamped_frame_prestretch_is_one_step_free_edges_the_configured_steps():
    """Every part clamped: each prestretch step starts from the homogeneous state, so one
    step is solved (the closed-form state, above); with free edges the configured steps."""
    cfg = config.replace(_cfg([3.5, 2.5]), prestretch_steps=4)
    st = _state(cfg, full=False)
    info = st.solve_prestretch()
    assert info.steps == 1
    X = st.V.tabulate_dof_coordinates()[:, :2]
    u = st.w.x.array[st.V_to_W].reshape(-1, 2)
    np.testing.assert_allclose(u, X * [2.5, 1.5], rtol=0, atol=1e-12)
    overrides = {"mesh.n": 10, "loading.prestretch_steps": 4, "levelset.grid": 41}
    overrides.update({"optimization.holes_x": 4, "optimization.holes_y": 4})
    free = config.load("pure-shear", overrides=overrides)
    from dea_fenicsx.optim.analysis import Problem

    assert Problem.build(free).state.solve_prestretch().steps == 4


@pytest.mark.mpi
def test_clamped_frame_prestretch_factorises_once():
    """Every part clamped: after the Newton step from the homogeneous guess only lambda3 is
    off, and chord steps on that factorisation converge it (``PRESTRETCH_LAG``), to the
    state of Newton steps; ``lag_rtol = 0`` (always Newton) factorises at every step."""
    states = {}
    for lag in (0.0, 1e-2):
        cfg = config.from_dict({**_raw([3.5, 2.5]), "solver": {"lag_rtol": lag, **_PETSC}})
        st = _state(cfg, full=True)
        info = st.solve_prestretch()
        states[lag] = (info, st.solver.jacobian_assemblies, st.w.x.array.copy())
    (newton, n_newton, w_newton), (chord, n_chord, w_chord) = states[0.0], states[1e-2]
    assert newton.snes_iterations == chord.snes_iterations == 2
    assert (n_newton, n_chord) == (2, 1)
    np.testing.assert_allclose(w_chord, w_newton, rtol=0, atol=1e-12)


@pytest.mark.mpi
def test_a_nearly_incompressible_strip_with_free_edges_is_prestretched_on_a_conforming_mesh():
    """The VHB preset (bulk modulus 1000 G0) on a 44 x 30 mm strip clamped top and bottom
    at [1.8, 2.4], its equilibrium (branches off) on the sharp check's conforming mesh: the
    halved steps after the first failure are Newton steps. The chord steps of
    ``solver.lag_rtol`` reused the tangent on every small step and contracted too slowly
    to reach snes_atol in snes_max_it (stuck at [1.2, 1.36]: every sharp check of a lab's
    two-electrode run failed)."""
    from dea_fenicsx.optim.analysis import Problem
    from dea_fenicsx.optim.verify import conforming_state

    cfg = config.from_dict(
        {
            "name": "strip",
            "membrane": {
                "shape": "rectangle",
                "width_mm": 44.0,
                "height_mm": 30.0,
                "clamped": ["top", "bottom"],
                "prestretch": [1.8, 2.4],
            },
            "material": {"preset": "vhb4910-wang2016"},
            "targets": TARGETS,
            "mesh": {"n": 12},
        }
    )
    grid = Problem.build(cfg).grid
    state = conforming_state(cfg, grid, -(grid.X + 10e-3))  # the electrode left of -10 mm
    state.fields.viscous.switch.value = 0.0  # the equilibrium branch alone, as solve's
    info = state.solve_prestretch()
    assert info.halvings > 0  # the case of the halved steps
    x = state.V.tabulate_dof_coordinates()[:, :2]
    u = state.w_pre[state.V_to_W].reshape(-1, 2)
    top = np.isclose(x[:, 1], 15e-3)
    np.testing.assert_allclose(u[top], x[top] * [0.8, 1.4], rtol=0, atol=1e-12)  # the frame's
