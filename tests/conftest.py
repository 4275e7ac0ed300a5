"""Shared test set-up: import the package first (it fixes the VTK/DOLFINx load order),
states that several test modules solve, and a log handler of the tests' own."""

import logging

import pytest
from hypothesis import settings

import dea_fenicsx  # noqa: F401

# the property tests draw the same examples on every run (a fixed seed): a draw that finds a
# fault fails every run, not one run in some, and the suite passes or fails as a whole
settings.register_profile("fixed", derandomize=True, database=None)
settings.load_profile("fixed")


def pytest_collection_modifyitems(config, items):
    """With the C helpers disabled (``DEA_FENICSX_NO_C=1``: ``make test`` runs the state
    tests so, on the petsc backend), the tests of the fast path itself are skipped."""
    from dea_fenicsx.linalg import clib

    if not clib.disabled():
        return
    skip = pytest.mark.skip(reason=f"tests the fast backend, disabled by {clib.DISABLE_ENV}")
    for item in items:
        if "fast_path" in item.keywords:
            item.add_marker(skip)


class Told(logging.Handler):
    """The package's log records from ``level`` on, read by a handler of the test's own:
    once a command run in-process configured the package's logging, caplog sees none of
    them (``text``: their messages, one a line; ``messages``: the list)."""

    def __init__(self, level: int = logging.WARNING) -> None:
        super().__init__(level)
        self.messages: list[str] = []

    @property
    def text(self) -> str:
        return "".join(m + "\n" for m in self.messages)

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def loaded_state(diagonal: str, n: int, seed: int = 4):
    """A membrane state at 3 kV/mm (the field on: the tangent has all its terms) on an
    ``n`` x ``n`` structured mesh, for a small random design (fixed seed)."""
    import numpy as np
    from mpi4py import MPI

    from dea_fenicsx import config
    from dea_fenicsx.meshes import MembraneMeshParams, square_membrane
    from dea_fenicsx.state import MembraneState

    cfg = config.from_dict(
        {
            "name": "test",
            "targets": [{"point_mm": [10.0, 0.0], "direction": [1.0, 0.0]}],
            "mesh": {"n": n, "diagonal": diagonal},
        }
    )
    data = square_membrane(
        MPI.COMM_WORLD, MembraneMeshParams(n=n, structured=True, diagonal=diagonal)
    )
    st = MembraneState(cfg, data)
    rng = np.random.default_rng(seed)
    st.set_design_values(1e-3 * rng.standard_normal(st.design.x.array.size))
    st.solve_prestretch()
    st.E.value = 3.0e7
    st.solve(warm=True)
    return st


def taylor_rates(f, g, phi, dphi, hs):
    """Convergence rates of ``|f(phi + h dphi) - f(phi)|`` (about 1) and of the remainder
    ``|f(phi + h dphi) - f(phi) - h <g, dphi>|`` (about 2 for an exact gradient ``g``) over
    the steps ``hs``."""
    import numpy as np

    f0 = f(phi)
    r0, r1 = [], []
    for h in hs:
        fh = f(phi + h * dphi)
        r0.append(abs(fh - f0))
        r1.append(abs(fh - f0 - h * np.sum(g * dphi)))
    print("remainders without / with gradient:", r0, r1)
    return np.log2(np.array(r0[:-1]) / r0[1:]), np.log2(np.array(r1[:-1]) / r1[1:])
