"""The viscoelastic membrane stepped forward in time under a voltage history.

Each time step is backward Euler: the state at ``t_n+1`` solves the equilibrium with the
internal variables at ``t_n+1``, which solve the local backward-Euler law at the state's
``C``. The two are iterated to a fixed point (a warm SNES solve at fixed ``C_v``, then the
pointwise update of ``C_v``) until ``C_v`` changes by less than ``tol``; the converged pair
is the monolithic backward-Euler step. At ``t = 0`` the prestretched membrane is fully
relaxed (``C_v = C``), or has been held prestretched for a given time from its virgin state,
and the voltage history starts.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from mpi4py import MPI

from dea_fenicsx.config.history import ElectrodeHistories, VoltageHistory
from dea_fenicsx.state.errors import SolverDivergedError

#: Steps of a held prestretch (``held_prestretch``), growing geometrically over the hold.
HOLD_STEPS = 20
#: Past iterates of the Anderson mixing of a time step's fixed point (0: plain iteration).
ANDERSON_MEMORY = 3


@dataclass
class TimeResponse:
    """The response at ``times`` (s, 0 first): voltages (V), each target's directional
    displacement (m, rows per time), and per step the fixed-point iterations and SNES
    iterations taken."""

    times: list[float] = field(default_factory=list)
    voltages: list[float] = field(default_factory=list)
    displacements: list[np.ndarray] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    snes_iterations: list[int] = field(default_factory=list)

    def record(self, state, t: float, voltage, its: int = 0, snes: int = 0) -> None:
        """Append the state's values at ``t`` (``voltage``: V, a list with several
        electrodes)."""
        self.times.append(float(t))
        self.voltages.append(voltage if isinstance(voltage, list) else float(voltage))
        self.displacements.append(state.directional_displacements().copy())
        self.iterations.append(its)
        self.snes_iterations.append(snes)


def drive(state, history, t: float) -> tuple[float, float | list[float]]:
    """Set the electrodes' voltages of ``history`` at ``t``: the voltage to solve at (V)
    and what the response records (V; one per electrode with ``ElectrodeHistories``)."""
    if isinstance(history, ElectrodeHistories):
        volts = history.voltages(t)
        return state.fields.set_electrode_voltages(volts), volts
    v = history.voltage(t)
    return v, v


def relaxed_prestretch(state) -> None:
    """Solve the prestretch with the branches off, then relax them (``C_v = C``): the branches
    are stress-free, so the state stays in equilibrium with them on."""
    viscous = state.fields.viscous
    viscous.switch.value = 0.0
    state.solve_prestretch()
    viscous.relax()
    viscous.switch.value = 1.0


def prestretch(state, hold: float | None, tol: float = 1e-10) -> None:
    """The prestretched state at ``t = 0`` of a march (the reference of its displacements,
    and the membrane a mask is painted on): fully relaxed (``hold`` None,
    ``relaxed_prestretch``) or held ``hold`` s (``held_prestretch``)."""
    if hold is None:
        relaxed_prestretch(state)
    else:
        held_prestretch(state, hold, tol=tol)


def held_prestretch(state, hold: float, steps: int = HOLD_STEPS, tol: float = 1e-10) -> None:
    """The frame's prestretch applied at ``t = -hold`` to the virgin membrane (``C_v = I``:
    the branches carry their share at once), then held at zero voltage for ``hold`` s in
    ``steps`` steps growing geometrically (relaxation is fastest at first); the state at
    ``t = 0`` is the reference of the displacements."""
    viscous = state.fields.viscous
    viscous.switch.value = 1.0
    viscous.virgin()
    state.solve_prestretch()
    # the first step a tenth of the fastest relaxation time at most: a step much longer
    # than it from C_v = I is beyond the pointwise Newton's reach
    first = min(1e-3 * hold, 0.1 * min(br.tau for br in viscous.branches))
    t_prev = 0.0
    for t in np.geomspace(first, hold, steps):
        viscous.begin_step(t - t_prev)
        _step(state, 0.0, t - hold, tol, 500)
        t_prev = t
    state.path.set_reference()


class FixedPointMixing:
    """Anderson mixing of the fixed point ``C_v <- update(solve(C_v))`` of a time step.

    The iteration converges linearly (the state and its internal variables pull each other
    a little less each time); with the last ``memory`` pairs of (iterate, update) the next
    iterate is the update minus the combination of past update changes that best cancels
    the residual ``update - iterate`` (least squares over every rank's owned values), the
    standard type-II Anderson step. The fixed point, and so the step's solution, is the same.
    """

    def __init__(self, viscous, memory: int | None = None) -> None:
        self.viscous = viscous
        self.memory = ANDERSON_MEMORY if memory is None else memory
        imap = viscous.space.dofmap.index_map
        owned, size = imap.size_local * viscous.space.dofmap.index_map_bs, viscous.q[0].x.array.size
        # the owned values of every branch in the stacked vector (inner products once each)
        self.owned = np.concatenate(
            [np.arange(k * size, k * size + owned) for k in range(len(viscous.q))]
        )
        self.size = size
        self.history: list[tuple[np.ndarray, np.ndarray]] = []  # (g, f) of past iterates
        self.start: np.ndarray | None = None
        self.unmixed: np.ndarray | None = None  # the last update, before it was mixed

    def _values(self) -> np.ndarray:
        return np.concatenate([q.x.array for q in self.viscous.q])

    def before(self) -> None:
        """Keep the iterate the update starts from."""
        self.start = self._values()

    def after(self) -> None:
        """Replace the update just made by the mixed iterate."""
        g = self._values()
        f = g - self.start
        self.history.append((g, f))
        if len(self.history) > self.memory + 1:
            self.history.pop(0)
        if len(self.history) < 2 or self.memory == 0:
            return
        pairs = list(zip(self.history[:-1], self.history[1:], strict=True))
        dG = np.stack([b[0] - a[0] for a, b in pairs], axis=1)
        dF = np.stack([b[1] - a[1] for a, b in pairs], axis=1)
        mine, comm = self.owned, self.viscous.comm
        gram = comm.allreduce(dF[mine].T @ dF[mine], op=MPI.SUM)
        rhs = comm.allreduce(dF[mine].T @ f[mine], op=MPI.SUM)
        gamma = np.linalg.lstsq(gram, rhs, rcond=1e-12)[0]
        self._set(g - dG @ gamma)
        self.unmixed = g

    def _set(self, values: np.ndarray) -> None:
        n = self.size
        for k, q in enumerate(self.viscous.q):
            q.x.array[:] = values[k * n : (k + 1) * n]

    def undo(self) -> bool:
        """Back to the last update unmixed, and no more mixing in this step (a mixed iterate
        the pointwise update could not start from: long steps far from relaxed); whether
        there was a mixed iterate to undo."""
        if self.unmixed is None:
            return False
        self._set(self.unmixed)
        self.unmixed, self.memory, self.history = None, 0, []
        return True


def _step(state, voltage: float, t: float, tol: float, max_iterations: int) -> tuple[int, int]:
    """One backward-Euler step to ``t`` at ``voltage``: the fixed point of the state and its
    internal variables, Anderson-mixed; (fixed-point iterations, SNES iterations)."""
    viscous = state.fields.viscous
    mixing = FixedPointMixing(viscous)
    snes = 0
    for its in range(1, max_iterations + 1):
        try:
            snes += state.path.solve_at(voltage)
        except SolverDivergedError as err:
            # e.g. creep past the limit point of the equilibrium branch
            reason = f"t = {t:g} s: {err.reason}"
            raise SolverDivergedError(
                err.voltage_reached, voltage, reason, snes + err.iterations
            ) from err
        mixing.before()
        try:
            change = viscous.update()
        except RuntimeError:
            if not mixing.undo():
                raise
            continue  # the state again, from the last update unmixed
        # branches all of modulus 0 do not act on the state: one solve is the step
        if change <= tol or viscous.inert:
            return its, snes
        mixing.after()
    reason = f"t = {t:g} s: no fixed point in {max_iterations} iterations"
    raise SolverDivergedError(voltage, voltage, reason, snes)


def march(
    state,
    history: VoltageHistory,
    times,
    tol: float = 1e-10,
    max_iterations: int = 500,
    on_step: Callable[[float], None] | None = None,
    hold: float | None = None,
) -> TimeResponse:
    """Step ``state`` (a ``MembraneState`` of a viscoelastic config) through ``times``.

    Args:
        state: The membrane state; its config has ``branches``.
        history: The voltage history (``ElectrodeHistories``: one per electrode).
        times: Increasing times (s) after 0.
        tol: Fixed-point tolerance on the components of ``C_v``.
        max_iterations: Fixed-point iterations allowed per step.
        on_step: Called with each time (0 included) once its state is converged (fields
            to write, values to keep).
        hold: How long the prestretch was held before t = 0 (s); None: fully relaxed.

    Raises:
        ValueError: for a hyperelastic state or times that do not increase from 0.
        SolverDivergedError: naming the time step whose solve or fixed point failed.
    """
    viscous = state.fields.viscous
    if viscous is None:
        raise ValueError("march needs a viscoelastic material (material branches)")
    times = np.asarray(times, dtype=float)
    if times.size == 0 or times[0] <= 0 or np.any(np.diff(times) <= 0):
        raise ValueError("times must increase from t > 0")
    prestretch(state, hold, tol)
    out = TimeResponse()
    v0, shown = drive(state, history, 0.0)
    if v0 != 0.0:
        state.path.solve_at(v0)  # the instantaneous response: no time to flow
    out.record(state, 0.0, shown)
    if on_step is not None:
        on_step(0.0)
    t_prev = 0.0
    for t in times:
        viscous.begin_step(t - t_prev)
        voltage, shown = drive(state, history, t)
        its, snes = _step(state, voltage, t, tol, max_iterations)
        out.record(state, t, shown, its, snes)
        if on_step is not None:
            on_step(float(t))
        t_prev = t
    return out
