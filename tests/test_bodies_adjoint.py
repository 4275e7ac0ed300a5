"""Taylor tests of the grid gradient dJ/dphi with a glued body: a stiff plate off the
centre carrying a spring along an oblique direction and a dead force, an objective mixing
the plate's mean displacement, its mean rotation and a point target (serial and under
mpirun -n 2)."""

import tomllib
from importlib import resources

import numpy as np
import pytest
from conftest import taylor_rates

from dea_fenicsx import config
from dea_fenicsx.optim import initial_design
from dea_fenicsx.optim.adjoint import Adjoint
from dea_fenicsx.optim.analysis import Problem

TIGHT = {"snes_rtol": 1e-13, "snes_atol": 1e-11, "snes_stol": 0.0, "snes_max_it": 50}


def _plate() -> config.Config:
    raw = {
        "name": "plate-taylor",
        "membrane": {"prestretch": 2.0},
        "bodies": [
            {
                "name": "plate",
                "center_mm": [2.0, -1.0],
                "radius_mm": 5.0,
                "spring_N_per_mm": 0.05,
                "direction": [1.0, 0.5],
                "force_N": [0.02, -0.01],
            }
        ],
        "targets": [
            {"body": "plate", "direction": [1.0, 0.3]},
            {"body": "plate", "rotation": True},
            {"point_mm": [10.0, 5.0], "direction": [0.0, 1.0]},
        ],
        "mesh": {"n": 12},
        "levelset": {"grid": 41, "smoothing_mm": 1.5},
        "solver": {"petsc": TIGHT},
    }
    return config.from_dict(raw)


def _free(grid, phi: np.ndarray) -> np.ndarray:
    """Nodes where the plate's bound (``Grid.excluded``: the plate a keep-out zone) does not
    hold ``phi`` and the perturbations (below 0.1 mm) leave it so: the objective of the held
    level set is not differentiable where the bound holds it (its derivative is 0 on one
    side), and the optimiser's steps there are the bound's (``Trial.contact``)."""
    return phi < np.minimum.reduce(grid.excluded) - 1e-4


@pytest.mark.mpi
def test_taylor_objective_gradient_with_a_body_spring_force_and_rotation():
    problem = Problem.build(_plate())
    grid = problem.grid
    assert grid.excluded  # the electrode is held off the plate (a keep-out zone)
    phi = initial_design(problem.cfg, grid) - 1e-3 * (grid.X + 0.3 * grid.Y) / 0.02

    def J(p):
        problem.solve(p)
        return problem.state.objective()

    J(phi)
    rows = problem.state.directional_displacements()
    # every kind of target moves: the plate along its direction, its rotation, the point
    assert np.all(np.abs(rows) > 1e-7), rows
    g = Adjoint(problem.state).grid_gradient(problem.transfer)
    assert np.abs(g).max() > 0
    rng = np.random.default_rng(1)
    dphi = 1e-3 * (1 + grid.X / 0.04 + 0.5 * grid.Y / 0.04 + 0.3 * rng.uniform(-1, 1, grid.shape))
    dphi = dphi * _free(grid, phi)
    rate0, rate1 = taylor_rates(J, g, phi, dphi, [0.04, 0.02, 0.01, 0.005])
    assert np.all(rate0 > 0.8) and np.all(rate0 < 1.2), rate0
    assert np.all(rate1 > 1.9), rate1


@pytest.mark.mpi
def test_taylor_load_cases_mixing_body_rotation_and_point_targets():
    """The plate case with its y load case aiming at the plate, its rotation and a point:
    the gradient of the weighted sum of the load cases, both electrodes perturbed."""
    from dea_fenicsx.cases import intuitive_electrodes
    from dea_fenicsx.optim.loadcases import LoadCaseSet

    raw = tomllib.loads(resources.files("dea_fenicsx.cases").joinpath("plate.toml").read_text())
    raw["load_cases"][1]["weight"] = 0.7
    raw["load_cases"][1]["targets"] += [
        {"body": "plate", "rotation": True},
        {"point_mm": [12.0, 6.0], "direction": [1.0, 1.0]},
    ]
    raw.update(mesh={"n": 12}, levelset={"grid": 41, "smoothing_mm": 1.5})
    raw["solver"] = {"petsc": TIGHT}
    problem = Problem.build(config.from_dict(raw))
    cases = LoadCaseSet(problem, Adjoint(problem.state))
    grid = problem.grid
    phi = np.array(intuitive_electrodes(problem.cfg, grid))

    def J(p):
        return cases.solve(list(p), gradient=False)[1]

    _, _, grads = cases.solve(list(phi), gradient=True)
    assert np.all(np.abs(cases.displacements[1]) > 1e-7), cases.displacements
    rng = np.random.default_rng(2)
    dphi = 1e-3 * (1 + grid.X / 0.04 + 0.3 * rng.uniform(-1, 1, (2, *grid.shape)))
    dphi = dphi * np.array([_free(grid, p) for p in phi])
    rate0, rate1 = taylor_rates(J, np.array(grads), phi, dphi, [0.04, 0.02, 0.01, 0.005])
    assert np.all(rate0 > 0.8) and np.all(rate0 < 1.2), rate0
    assert np.all(rate1 > 1.9), rate1
