r"""The phase schedule of an optimisation: which area constraint and which smoothing hold.

A run is a sequence of phases, each ``(at_most, smoothing)``: the area held at f first
(the paper's equality); with ``area_constraint = "at-most"`` then the inequality
(:math:`\lambda \ge 0`) from that settled design, so that the area only shrinks where
that gains (a flow that may shrink from the start settles in a worse optimum); with
``smoothing_continuation`` < 1 last the smoothed electrode made sharper, the area held at
the settled design's. A flow started with the narrower Heaviside sees the sensitivity in a
narrower band and settles in a worse optimum; an "at-most" phase at the narrower one
wanders off its settled area without gain. The schedule is the same for one electrode and
for several (each holds its own area).

With ``design.feature_continuation`` = c > 1 a first phase holds c times the minimum
feature (``radii``: the clean-up's radius of each phase, ``features.FeatureFilter``): the
slits and fingers a holes start leaves narrower than that close while the design is
still coarse, and the phases after it refine at the minimum feature itself.
"""

from __future__ import annotations

from dea_fenicsx import levelset
from dea_fenicsx.config import Config
from dea_fenicsx.optim.features import FeatureFilter
from dea_fenicsx.optim.loopstate import LoopState
from dea_fenicsx.optim.step import ProjectedStep
from dea_fenicsx.optim.stopping import StopRule


class PhaseSchedule:
    """The phases of a run, and their settings applied to the parts that use them: the
    step's constraint and smoothing, the stop rule's phase start, the state's Heaviside."""

    def __init__(
        self,
        cfg: Config,
        grid: levelset.Grid,
        projection: ProjectedStep,
        stop: StopRule,
        eps,
        features: FeatureFilter | None = None,
    ) -> None:
        self.cfg = cfg
        self.projection = projection
        self.stop = stop
        self.eps = eps  # the state's Heaviside half width (a UFL constant)
        self.features = features
        smoothing = cfg.smoothing
        final = max(
            cfg.optimization["smoothing_continuation"] * smoothing, 0.5 * min(grid.dx, grid.dy)
        )
        inequality = cfg.optimization["area_constraint"] == "at-most"
        self.phases = [(False, smoothing)] + [(True, smoothing)] * inequality
        if final < smoothing * (1 - 1e-9):
            self.phases.append((False, final))
        self.radii = [cfg.feature_radius] * len(self.phases)
        if cfg.feature_continuation > 1.0:
            self.phases.insert(0, (False, smoothing))
            self.radii.insert(0, cfg.feature_continuation * cfg.feature_radius)

    def apply(self, phase: int, start: int) -> None:
        """Set the parts to ``phases[phase]``, begun at iteration ``start``."""
        self.projection.at_most, eps = self.phases[phase]
        if self.features is not None:
            self.features.radius = self.radii[phase]
        self.stop.enter(start, refinement=eps != self.cfg.smoothing)
        if eps != self.projection.smoothing:
            self.smooth(eps)

    def enter(self, loop: LoopState, phase: int, start: int) -> None:
        """``loop`` enters ``phases[phase]`` at iteration ``start``.

        A new smoothing changes J and the densities of every design: the non-monotone
        reference of the acceptance test is dropped, so that the next design is compared
        with designs of its own smoothing only (the loop then begins the phase at the
        accepted design itself, ``Optimizer._begin_phase``).
        """
        smoothing = self.projection.smoothing
        loop.phase, loop.phase_start = phase, start
        self.apply(phase, start)
        if self.projection.smoothing != smoothing:
            loop.recent = []

    def next(self, loop: LoopState, start: int) -> bool:
        """At the end of a phase of the projected flow, enter the next.

        Returns:
            Whether a phase began at iteration ``start`` (the run goes on).
        """
        if not self.projection.projected or loop.phase + 1 >= len(self.phases):
            return False
        self.enter(loop, loop.phase + 1, start)
        return True

    def smooth(self, eps: float) -> None:
        """Use the Heaviside half width ``eps`` (m) on the grid and in the state's forms."""
        self.projection.smoothing = eps
        self.eps.value = eps
