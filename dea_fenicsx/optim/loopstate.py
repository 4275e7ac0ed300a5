"""The optimisation loop's state as one object, and its checkpoint.

``LoopState`` is everything the loop changes from one iteration to the next: the design to
evaluate next and its multipliers, the step, the reference objective, the step ladders,
the phase, the areas the phase holds, the density scale, the non-monotone references, the
last accepted iterate, a state constraint's feasibility and linearisation, and the records
(history, best design, counters). The parts of the
loop (``optimizer``) hold only settings and what they derive from the phase; a checkpoint
is this object written whole (``arrays``) and read whole (``restore``).

Designs are lists of level sets, one per electrode (one for the single electrode): the
loop works on N >= 1 electrodes alike. ``Designs.outside`` gives them the shape the rest
of the program sees (one ``(ny, nx)`` array, or ``(n, ny, nx)`` stacked).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from dea_fenicsx.config import Config
from dea_fenicsx.optim.constraints import StepConstraint
from dea_fenicsx.optim.history import (
    HISTORY_FIELDS,
    OptimizationResult,
    config_fingerprint,
    restore_records,
)
from dea_fenicsx.optim.stopping import Ladder


def fingerprint_json(cfg: Config) -> str:
    """The configuration a checkpoint records (``history.config_fingerprint``), as the
    JSON text written; the loop computes it once per run, not at every checkpoint
    (docs/performance.md)."""
    return json.dumps(config_fingerprint(cfg), sort_keys=True)


class Carry(NamedTuple):
    """What a new run takes over from another's last accepted iterate (a coarser level's,
    ``levels``): the area multipliers, the step (m), the density scale ``j_0`` the
    multipliers are in units of and the objective's scale ``jref`` (the intuitive design's
    ``|J|``; None: the new run solves it)."""

    lam: np.ndarray
    step: float
    scale: float | None
    jref: float | None = None


@dataclass
class Iterate:
    """An accepted design and what the next step is computed from (per electrode: level
    set, gradient, density, multiplier)."""

    phi: list[np.ndarray]
    objective: float  # scaled objective J / |J_ref|
    constraint: float  # (area - f |D|) / |D| (smoothed area for the augmented Lagrangian)
    gradient: list[np.ndarray]  # exact grid gradients of the scaled objective
    density: list[np.ndarray]  # shape-gradient densities j / j_0, extended off the interface
    lam: np.ndarray  # the area multipliers
    xi: float  # the penalty (augmented Lagrangian; 0 in the projected flow)


@dataclass
class LoopState:
    """Everything the optimisation loop carries from one iteration to the next."""

    phi: list[np.ndarray]  # the design to evaluate next
    lam: np.ndarray  # its area multipliers
    xi: float  # the penalty of the augmented Lagrangian
    step: float  # pseudo-time step (m): the largest boundary motion, |V_n| <= 1
    targets: np.ndarray  # the area fraction each electrode holds in this phase
    result: OptimizationResult
    motion: float = 0.0  # the largest boundary motion of the step to ``phi`` (m)
    jref: float | None = None  # |J| of the intuitive design: the objective's scale
    ladder: Ladder = field(default_factory=Ladder)
    phase: int = 0  # index into ``PhaseSchedule.phases``
    phase_start: int = 0  # first iteration of the phase
    scale: float | None = None  # j_0, the density scale (``ProjectedStep.scale``)
    # (scaled J, smoothed area fractions) of the last accepted iterates: the non-monotone
    # reference of the acceptance test
    recent: list[tuple[float, np.ndarray]] = field(default_factory=list)
    prev: Iterate | None = None  # the last accepted iterate
    # a state constraint's: the last accepted design is within its margin, and the
    # linearised margin the next steps keep (``constraints.MarginConstraint``)
    feasible: bool = False
    constraint: StepConstraint | None = None
    # the unwired area (m^2) the clean-up dropped from ``phi``, and whether the retries of
    # this iteration join such parts back instead (``optimizer._rejected``)
    dropped: float = 0.0
    rejoin: bool = False

    @property
    def iteration(self) -> int:
        """The iteration about to run (accepted iterations so far)."""
        return len(self.result.history)

    def arrays(self, fingerprint: str, outside) -> dict[str, np.ndarray]:
        """The checkpoint's arrays (``history.read_checkpoint`` checks them);
        ``fingerprint`` is the run's configuration (``fingerprint_json``), ``outside``
        maps a list of level sets to the shape written (``Designs.outside``)."""
        result = self.result
        phi = outside(self.phi)
        first = result.history[0] if result.history else {}
        extra = [k for k in first if k not in HISTORY_FIELDS]
        hist = np.array([[r[k] for k in HISTORY_FIELDS] for r in result.history], dtype=float)
        arrays = {
            "phi": phi,
            "lam": np.asarray(self.lam, dtype=float),
            **{k: np.float64(getattr(self, k)) for k in ("xi", "step", "motion")},
            "jref": np.float64(1.0 if self.jref is None else self.jref),
            **{k: np.int64(v) for k, v in self.ladder.counts().items()},
            "phase": np.int64(self.phase),
            "feasible": np.int64(self.feasible),
            "dropped": np.float64(self.dropped),
            "rejoin": np.int64(self.rejoin),
            "phase_start": np.int64(self.phase_start if self.phase else -1),
            "targets": np.asarray(self.targets, dtype=float),
            "history": hist.reshape(-1, len(HISTORY_FIELDS)),
            # the per-electrode and per-load-case columns of several electrodes
            "extra_names": np.array(extra, dtype=str),
            "extra": np.array([[r[k] for k in extra] for r in result.history], dtype=float).reshape(
                len(result.history), len(extra)
            ),
            "snapshots": np.array(result.snapshots).reshape(-1, *phi.shape),
            "snapshot_iterations": np.array(result.snapshot_iterations, dtype=np.int64),
            "rejected": np.int64(result.rejected),
            "reason": np.array(result.reason),
            "best_iteration": np.int64(result.best_iteration),
            # no feasible design yet: 0, not the -inf it starts from (no Inf in a file)
            "best_objective_mm": np.float64(
                result.best_objective_mm if result.best_iteration >= 0 else 0.0
            ),
            "best_phi": result.best_phi if result.best_phi is not None else np.zeros_like(phi),
            "config": np.array(fingerprint),
        }
        if self.constraint is not None:
            arrays.update(
                constraint_gradient=self.constraint.gradient,
                constraint_density=self.constraint.density,
                constraint_slack=np.float64(self.constraint.slack),
            )
        prev = self.prev
        if prev is not None:
            arrays.update(
                prev_phi=outside(prev.phi),
                prev_J=np.float64(prev.objective),
                prev_c=np.float64(prev.constraint),
                prev_g=outside(prev.gradient),
                prev_v=outside(prev.density),
                prev_lam=np.asarray(prev.lam, dtype=float),
                prev_xi=np.float64(prev.xi),
                scale=np.float64(self.scale),
                recent=np.array([[j, *a] for j, a in self.recent], dtype=float).reshape(
                    len(self.recent), 1 + len(self.lam)
                ),
            )
        return arrays

    @classmethod
    def restore(cls, data: dict[str, np.ndarray], result: OptimizationResult, inside) -> LoopState:
        """The state a checkpoint's ``data`` holds (``arrays``), its records into
        ``result``; ``inside`` maps a written design to a list of level sets."""
        restore_records(data, result)
        result.reason = str(data["reason"])
        loop = cls(
            phi=inside(data["phi"]),
            lam=np.atleast_1d(np.asarray(data["lam"], dtype=float)).copy(),
            xi=float(data["xi"]),
            step=float(data["step"]),
            targets=np.asarray(data["targets"], dtype=float).copy(),
            result=result,
            motion=float(data["motion"]),
            jref=float(data["jref"]),
            ladder=Ladder.restore(data),
            phase=int(data["phase"]) if int(data["phase_start"]) >= 0 else 0,
            phase_start=max(int(data["phase_start"]), 0),
            feasible=bool(data["feasible"]),
            # a checkpoint of before the rejoining retries: none pending
            dropped=float(data.get("dropped", 0.0)),
            rejoin=bool(data.get("rejoin", False)),
        )
        if "constraint_gradient" in data:
            loop.constraint = StepConstraint(
                data["constraint_gradient"],
                data["constraint_density"],
                float(data["constraint_slack"]),
            )
        if "prev_phi" in data:
            loop.scale = float(data["scale"])
            loop.recent = [(float(r[0]), r[1:]) for r in data["recent"]]
            loop.prev = Iterate(
                inside(data["prev_phi"]),
                float(data["prev_J"]),
                float(data["prev_c"]),
                inside(data["prev_g"]),
                inside(data["prev_v"]),
                np.asarray(data["prev_lam"], dtype=float).copy(),
                float(data["prev_xi"]),
            )
        return loop
