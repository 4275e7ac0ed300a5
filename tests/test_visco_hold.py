"""A prestretch held for a time before the voltage: the virgin membrane stretched at once
(C_v = I), then relaxing at zero field, against the ODE of test_visco_reference started
there; and a long hold is the fully relaxed start."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq
from test_visco_reference import BRANCHES, _rates, _s33, _thickness
from test_visco_state import RAMP_HISTORY, _cfg, _homogeneous, _state

from dea_fenicsx.config.history import time_grid
from dea_fenicsx.state.timestep import held_prestretch, march

HOLD = 2.0


def _ode_after_hold():
    """(lambda3, a_1, b_1, ...) after HOLD s at zero field from the virgin prestretch."""
    virgin = [(1.0, 1.0)] * len(BRANCHES)
    l3 = brentq(lambda x: _s33(x, 0.0, virgin), 0.05, 1.0, xtol=1e-15)
    guess = [l3]

    def rhs(t, y):
        ab = list(zip(y[0::2], y[1::2], strict=True))
        guess[0] = _thickness(0.0, ab, guess[0])
        return _rates(guess[0], ab)

    y0 = np.ones(2 * len(BRANCHES))
    sol = solve_ivp(rhs, (0.0, HOLD), y0, method="Radau", rtol=1e-12, atol=1e-14)
    y = sol.y[:, -1]
    ab = list(zip(y[0::2], y[1::2], strict=True))
    return np.concatenate([[_thickness(0.0, ab, guess[0])], y]), l3


@pytest.mark.mpi
def test_a_held_prestretch_relaxes_like_the_ode_at_first_order():
    ref, l3_virgin = _ode_after_hold()
    errors = []
    for steps in (20, 40):
        st = _state(_cfg(BRANCHES))
        held_prestretch(st, HOLD, steps=steps)
        fe = _homogeneous(st)
        errors.append(np.abs(fe - ref).max())
    # the hold moved the state: the branches relaxed from C_v = I
    assert np.abs(ref[1:] - 1).min() > 0.05 and abs(ref[0] - l3_virgin) > 1e-4
    rate = math.log2(errors[0] / errors[1])
    # backward Euler on steps growing to a third of the hold: a few per cent, first order
    assert errors[1] < 0.03 * np.abs(ref).max() and 0.8 < rate < 1.2, (errors, rate)


def _half():
    """A half electrode: the target moves."""
    st = _state(_cfg(BRANCHES))
    st.set_design_values(-st.Q.tabulate_dof_coordinates()[:, 0])
    return st


@pytest.mark.mpi
def test_a_long_hold_is_the_fully_relaxed_start():
    times = time_grid(2.0, 0.25)
    relaxed = march(_half(), RAMP_HISTORY, times)
    assert abs(relaxed.displacements[-1][0]) > 1e-4
    held = march(_half(), RAMP_HISTORY, times, hold=1e4)
    np.testing.assert_allclose(held.displacements, relaxed.displacements, rtol=1e-6, atol=1e-12)
    short = march(_half(), RAMP_HISTORY, times, hold=0.5)
    # a membrane held briefly is stiffer under the voltage: its branches still carry stress
    assert not np.allclose(short.displacements[-1], relaxed.displacements[-1], rtol=1e-3)
