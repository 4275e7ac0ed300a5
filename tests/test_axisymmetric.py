"""The axisymmetric reference of the circular membrane (tests/axisymmetric.py) on its own:
its energy is the one of ``dea_fenicsx.forms``, its stresses that energy's derivatives, the
homogeneous full-electrode state in closed form, and a disk electrode against a direct
minimisation of the same energy on a radial mesh (a different discretisation)."""

from __future__ import annotations

import numpy as np
import pytest
import ufl
from axisymmetric import Model, homogeneous_thickness_stretch, solve
from scipy.optimize import root

from dea_fenicsx import forms

B, LP, VOLT = 0.02, 3.0, 6000.0
MODELS = [Model(), Model(material="gent", jm=100.0)]


@pytest.mark.parametrize("model", MODELS, ids=["neo-hookean", "gent"])
def test_energy_is_the_forms_one_and_stresses_its_derivatives(model):
    rng = np.random.default_rng(3)
    constants = {"mu": model.mu, "kappa": model.kappa}
    if model.material == "gent":
        constants["jm"] = model.jm
    for l1, l2, l3, chi in np.c_[
        rng.uniform(1, 4, (5, 2)), rng.uniform(0.1, 1, 5), [0, 1] * 2 + [0.3]
    ]:
        F = ufl.as_matrix([[l1, 0, 0], [0, l2, 0], [0, 0, l3]])
        field = VOLT / model.thickness
        expected = float(
            forms.total_energy_density(F, model.material, constants, model.permittivity, field, chi)
        )
        assert model.energy(l1, l2, l3, field, chi) == pytest.approx(expected, rel=1e-13)
        s = model.stresses(l1, l2, l3, field, chi)
        for i in range(3):
            args = [complex(l1), complex(l2), complex(l3)]
            args[i] += 1e-30j
            ds = np.imag(model.energy(*args, field, chi)) / 1e-30
            assert s[i] == pytest.approx(ds, rel=1e-12, abs=1e-9 * model.mu)


@pytest.mark.parametrize("model", MODELS, ids=["neo-hookean", "gent"])
@pytest.mark.parametrize(
    ("electrode", "voltage"), [(B, VOLT), (2 * B, VOLT), (0.0, VOLT), (B / 2, 0.0)]
)
def test_homogeneous_states_in_closed_form(model, electrode, voltage):
    """Full electrode, or no field: x = lambda_p X, lambda_3 the root of s_3 = 0."""
    sol = solve(model, B, LP, voltage, electrode)
    R = np.linspace(0.0, B, 9)
    np.testing.assert_allclose(sol.radial_displacement(R), (LP - 1) * R, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(sol.stretches(R)[1], LP, rtol=1e-10)
    full = electrode >= B and voltage > 0
    field = voltage / model.thickness if full else 0.0
    l3 = homogeneous_thickness_stretch(model, LP, field, 1.0)
    np.testing.assert_allclose(sol.thickness_stretch(R), l3, rtol=1e-10)
    if full:  # the field thins the membrane
        assert l3 < homogeneous_thickness_stretch(model, LP)


def _minimised(model: Model, n: int, electrode: float) -> np.ndarray:
    """Nodal r of the P1 minimiser of H int W 2 pi R dR on n elements (midpoint rule)."""
    R = np.linspace(0.0, B, n + 1)
    h, mid = np.diff(R), 0.5 * (R[1:] + R[:-1])
    chi = (mid < electrode).astype(float)
    field = VOLT / model.thickness

    def gradient(inner):
        r = np.r_[0.0, inner * B, LP * B]
        l1, l2 = np.diff(r) / h, 0.5 * (r[1:] + r[:-1]) / mid
        l3 = model.plane_stress_l3(l1, l2, field, chi)
        s1, s2, _ = model.stresses(l1, l2, l3, field, chi)
        w = mid * h / (model.mu * B)  # 2 pi H dropped, scaled to order 1
        g = np.zeros(n + 1)
        g[1:] += w * s1 / h + w * s2 / (2 * mid)
        g[:-1] += -w * s1 / h + w * s2 / (2 * mid)
        return g[1:-1]

    found = root(gradient, LP * R[1:-1] / B, method="hybr", tol=1e-12)
    # stationary to round-off (the gradient is of order 1 away from it)
    assert np.max(np.abs(gradient(found.x))) < 1e-11
    return found.x * B


def test_disk_electrode_against_a_direct_minimisation():
    model = MODELS[0]
    sol = solve(model, B, LP, VOLT, B / 2)
    at = np.array([0.25, 0.5, 0.75]) * B
    u = sol.radial_displacement(at)
    errors = []
    for n in (40, 80):
        r = _minimised(model, n, B / 2)
        nodes = np.linspace(0.0, B, n + 1)[1:-1]
        errors.append(np.max(np.abs(np.interp(at, nodes, r) - at - u) / u))
    # second order in the radial mesh (measured 4.3e-7, 1.1e-7): the two agree
    assert errors[1] < 2e-7 and errors[1] < 0.3 * errors[0], errors
    # inside the disk the state is homogeneous (equibiaxial), outside it is not
    l2, l1 = sol.stretches(np.array([0.1, 0.3, 0.45, 0.6, 0.9]) * B)
    np.testing.assert_allclose(l1[:3], l2[:3], rtol=1e-7)
    assert abs(l1[3] - l2[3]) > 1e-3 and u[0] / at[0] > LP - 1
    # the radial stress is continuous across the electrode's edge
    s = sol.radial_stress(np.array([B / 2 * (1 - 1e-12), B / 2 * (1 + 1e-12)]))
    assert s[0] == pytest.approx(s[1], rel=1e-7)


def test_a_smooth_indicator_converges_to_the_sharp_disk():
    """chi(R) smoothed over +-eps about A: the radial displacement tends to the sharp
    disk's at first order in eps (the chi' term of d s_1/dR; without it the smooth
    indicator gave the field-free state)."""
    from dea_fenicsx.forms.energy import smoothstep

    model, B, A = Model(), 0.02, 0.01
    R = np.array([5e-3, 1e-2, 1.5e-2])
    sharp = solve(model, B, 3.0, 6e3, A).radial_displacement(R)
    errors = []
    for eps in (5e-4, 2.5e-4, 1.25e-4):
        chi = lambda r, e=eps: smoothstep(np.clip((A - np.asarray(r)) / e, -1.0, 1.0))  # noqa: E731
        # 400 initial nodes: from 100, solve_bvp refined the narrowest (1.25e-4 m) transition
        # past its 100000 nodes on one machine (another BLAS) and met the tolerance on others
        smooth = solve(model, B, 3.0, 6e3, chi, nodes=400)
        errors.append(np.abs(smooth.radial_displacement(R) - sharp))
    errors = np.array(errors)
    assert np.all(errors[-1] < 2e-3 * sharp)
    np.testing.assert_allclose(errors[:-1] / errors[1:], 2.0, rtol=0.1)
