"""The energy budget of a time march: under a held voltage the Gibbs energy falls by what
the branches dissipate (thermodynamic consistency of the model and the scheme), and a
membrane whose branches have no modulus dissipates nothing."""

import numpy as np
import pytest
from test_visco_reference import BRANCHES
from test_visco_state import _cfg, _state

from dea_fenicsx.config.history import VoltageHistory
from dea_fenicsx.state.timeenergy import EnergyBudget
from dea_fenicsx.state.timestep import march

# 4 kV from t = 0 on, held: the state at 0 is the instantaneous response
HELD = VoltageHistory("table", times=(0.0, 100.0), levels=(4.0, 4.0))


def _budget(branches, dt, end=2.0):
    st = _state(_cfg(branches))
    X = st.Q.tabulate_dof_coordinates()[:, 0]
    st.set_design_values(-X)  # a half electrode: an inhomogeneous state
    budget = EnergyBudget(st)
    times = np.arange(1, round(end / dt) + 1) * dt
    march(st, HELD, times, on_step=budget)
    return budget


@pytest.mark.mpi
def test_gibbs_energy_falls_by_the_energy_dissipated_at_first_order():
    errors = []
    for dt in (0.2, 0.1, 0.05):
        b = _budget(BRANCHES, dt)
        fall = b.gibbs[0] - b.gibbs[-1]
        assert b.dissipated[-1] > 0 and fall > 0
        assert np.all(np.diff(b.dissipated) >= 0) and np.all(np.diff(b.gibbs) <= 0)
        errors.append(abs(fall - b.dissipated[-1]) / b.dissipated[-1])
    rates = np.log2(np.array(errors[:-1]) / errors[1:])
    assert errors[-1] < 0.05, errors
    assert np.all(rates > 0.8), (errors, rates)


@pytest.mark.mpi
def test_branches_without_modulus_store_the_hyperelastic_energy_and_dissipate_nothing():
    inert = tuple(br._replace(mu=0.0) for br in BRANCHES)
    b = _budget(inert, 0.5, end=1.0)
    assert b.dissipated == [0.0, 0.0, 0.0]
    np.testing.assert_allclose(b.stored, b.stored[0], rtol=1e-10)
    assert b.stored[0] > 0
