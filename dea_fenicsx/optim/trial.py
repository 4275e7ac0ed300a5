r"""The trial design of an iteration: every electrode moved by the projected step.

Each level set moves with :math:`V_n = -s_e/(|s_e| + \delta)`, :math:`s_e = j_e/j_0 +
\lambda_e`, its own exact multiplier :math:`\lambda_e` found on the sharp area of the moved
level set (``ProjectedStep.project``). With several electrodes the multiplier is found
*after* the moved level set has been kept out of the others (``levelset.exclude``:
:math:`\phi_e \le -g - \phi_j`, :math:`g` the ``design_gap``: ``min_gap_mm`` in the
reference configuration plus a third of a grid spacing, the margin of the exported
outlines). So every trial design holds every area and the gap exactly (the gap at the grid
nodes, for 1-Lipschitz level sets; the reinitialisation after each step restores that).
The electrodes move in turn, in an order that alternates between iterations, so that none
has precedence where two meet.

Why a projection for the gap, not a constraint with its own multiplier or a multi-phase
level set (docs/decisions.md): the gap is a purely geometric, state-independent condition
that a step can meet exactly, with no adjoint, and the exclusion is the exact minimal
change (in max-norm) of one level set that meets it. An aggregated gap constraint would
hold it only to first order and add a search per pair; a vector level set would tie the
electrodes' areas together.

A state constraint (one electrode: the breakdown or tension margin, ``constraints``) adds
its density to the step's. The augmented-Lagrangian method (one electrode) moves with the
normalised :math:`V_n = -(j + \lambda + \xi c)` instead.
"""

from __future__ import annotations

import numpy as np

from dea_fenicsx import levelset
from dea_fenicsx.optim import constraints
from dea_fenicsx.optim.designs import Designs
from dea_fenicsx.optim.features import FeatureFilter
from dea_fenicsx.optim.loopstate import Iterate
from dea_fenicsx.optim.step import ProjectedStep


class TrialStep:
    """The step of every electrode of ``designs`` by the projected flow ``projection``."""

    def __init__(self, projection: ProjectedStep, designs: Designs) -> None:
        self.projection = projection
        self.designs = designs
        self.cfg = projection.cfg
        self.grid = projection.grid
        self.features = FeatureFilter(self.cfg, self.grid)
        self.dropped = 0.0  # the unwired area (m^2) the last trial's clean-up dropped

    def contact(self, phis: list[np.ndarray], e: int) -> np.ndarray:
        """Nodes where electrode ``e`` is within a tenth of a grid spacing of its bound
        ``min_j (-g - phi_j)`` and the grid's ``excluded`` bounds: where another electrode
        or a keep-out zone blocks its growth."""
        others = [p for j, p in enumerate(phis) if j != e]
        bound = levelset.exclude(np.full_like(phis[e], np.inf), others, self.designs.gap)
        for b in self.grid.excluded:
            bound = np.minimum(bound, b)
        return phis[e] > bound - 0.1 * min(self.grid.dx, self.grid.dy)

    def densities(
        self, phis: list[np.ndarray], grads: list[np.ndarray], regularize: bool = True
    ) -> list[np.ndarray]:
        """Each electrode's shape-gradient density (one scale ``j_0`` for all; ``regularize``
        as in ``ProjectedStep.density``).

        Where another electrode blocks growth (``contact``), the part of the gradient that
        asks for growth is left out before the density is regularised: the smoothing would
        spread it along the boundary, and grow the electrode next to the contact where the
        gradient itself asks for shrinking (a step that is no descent step).
        """
        out = []
        for e, (p, g) in enumerate(zip(phis, grads, strict=True)):
            if len(phis) > 1 or self.grid.excluded:
                g = np.where(self.contact(phis, e), np.maximum(g, 0.0), g)
            out.append(self.projection.density(p, g, regularize=regularize))
        return out

    def trial(
        self,
        it: Iterate,
        step: float,
        k: int,
        targets: np.ndarray,
        constraint: constraints.StepConstraint | None = None,
        reinit: bool = True,
        rejoin: bool = False,
    ) -> tuple[list[np.ndarray], np.ndarray, float]:
        """The design to evaluate at iteration ``k`` from the accepted iterate ``it``, each
        electrode holding its area fraction of ``targets``; ``constraint``: a state
        constraint's linearisation (one electrode); ``rejoin``: the clean-up joins a part
        the step cut off back to the wired electrode instead of dropping it. ``dropped``
        is then the unwired area (m^2) the clean-up dropped, all electrodes together.

        Returns:
            The level sets (reinitialised every ``reinit_every`` iterations, unless
            ``reinit`` is false: a retry), the multipliers they are recorded with and the
            largest boundary motion of the step (m).
        """
        phis, lams, motion = list(it.phi), np.array(it.lam, dtype=float), 0.0
        order = list(range(len(phis))) if k % 2 == 0 else list(reversed(range(len(phis))))
        if not self.projection.projected:
            phis[0], lams[0], motion = self._augmented(it, step)
        for e in order if self.projection.projected else []:
            phis[e], lams[e], m = self._project(it, phis, e, step, targets[e], constraint)
            motion = max(motion, m)
        signed = k % self.cfg.optimization["reinit_every"] == 0 and reinit
        if signed:
            phis = self._reinitialized(phis, order)
        self.dropped = 0.0
        if self.features.active:
            phis = self._cleaned(phis, order, signed, rejoin)
        return phis, lams, motion

    def _project(
        self,
        it: Iterate,
        phis: list[np.ndarray],
        e: int,
        step: float,
        target: float,
        constraint: constraints.StepConstraint | None,
    ) -> tuple[np.ndarray, float, float]:
        """Electrode ``e`` of ``it`` moved by ``step``, kept out of the others as they are
        in ``phis``: level set, multiplier, largest motion."""
        others = [p for j, p in enumerate(phis) if j != e]
        grid = self.grid
        keep_out = cap = None
        if others or grid.excluded or grid.forced:

            def keep_out(moved: np.ndarray) -> np.ndarray:
                # kept out of the others, and held by the zones (``Grid.hold``)
                gap = self.designs.gap
                return grid.hold(levelset.exclude(moved, others, gap), e, gap)

            # no growth where another electrode or a keep-out zone blocks it (``contact``):
            # there the move is cut by ``keep_out`` anyway, and the multiplier must hold
            # the area with the motion that can happen (else it grows the electrode
            # elsewhere, where that gains less, and the step is no descent step)
            cap = np.where(self.contact(phis, e), 0.0, np.inf)

        def project(phi, density, dt, lam0):
            return self.projection.project(phi, density, dt, lam0, target, keep_out, cap)

        lam0 = float(it.lam[e])
        if constraint is not None:
            return constraints.project_within(
                project, it.phi[e], it.density[e], step, lam0, constraint
            )
        return project(it.phi[e], it.density[e], step, lam0)

    def _augmented(self, it: Iterate, step: float) -> tuple[np.ndarray, float, float]:
        """The augmented-Lagrangian move of the one electrode: level set, multiplier and
        motion."""
        vn = -(it.density[0] + it.lam[0] + it.xi * it.constraint)
        vmax = np.abs(vn).max()
        vn = vn / vmax if vmax > 0 else vn
        moved = self.grid.hold(self.projection.move(it.phi[0], vn, step), 0)
        return moved, it.lam[0] + it.xi * it.constraint, step

    def _reinitialized(self, phis: list[np.ndarray], order: list[int]) -> list[np.ndarray]:
        """The level sets reinitialised, each area restored where that moved it by more
        than its tolerance, then kept apart again."""
        opt, p = self.cfg.optimization, self.projection
        out = []
        for e, (phi, f) in enumerate(zip(phis, self.designs.fractions, strict=True)):
            held = p.area_fraction(phi)
            phi = levelset.reinitialize(phi, self.grid)
            # the reinitialisation moves the contour by a fraction of a grid spacing; where
            # that changed the area by more than its tolerance (coarse grids, topology
            # changes), the constant shift that restores the projection's area (shifting at
            # every iteration made some designs zigzag between two states)
            if p.projected and abs(p.area_fraction(phi) - held) > opt["area_tol"] * f:
                tol = 1e-3 * opt["area_tol"] * f * p.domain_area
                phi = levelset.shift_to_area(phi, self.grid, held * p.domain_area, tol)
            # held by the zones again (the areas above are of the held level set already)
            out.append(self.grid.hold(phi, e, self.designs.gap))
        return self._separated(out, order)

    def _separated(self, phis: list[np.ndarray], order: list[int]) -> list[np.ndarray]:
        """The electrodes kept apart again (the reinitialisation or the clean-up moved
        contours by a fraction of a spacing)."""
        out = list(phis)
        for e in order if len(out) > 1 else []:
            others = [q for j, q in enumerate(out) if j != e]
            out[e] = levelset.exclude(out[e], others, self.designs.gap)
        return out

    def _cleaned(
        self, phis: list[np.ndarray], order: list[int], signed: bool, rejoin: bool
    ) -> list[np.ndarray]:
        """Every electrode cleaned (``features.FeatureFilter``: the minimum feature and
        area, the wiring), holding the area its step held, then kept apart again;
        ``signed``: the level sets have just been reinitialised; ``rejoin`` as in
        ``trial``."""
        p, tol = self.projection, self.cfg.optimization["area_tol"]
        out = []
        for e, (phi, f) in enumerate(zip(phis, self.designs.fractions, strict=True)):
            held = p.area_fraction(phi) * p.domain_area
            # restored beyond a tenth of the area tolerance only: the next step's
            # projection restores the area anyway (Case I "at-most" took 426 iterations
            # to converge with the area restored to 1e-3 of the tolerance at every
            # change), and a settled design's last phase holds its area to 1e-3
            cleaned = self.features.apply(
                phi, held, 0.1 * tol * f * p.domain_area, signed, e, rejoin
            )
            self.dropped += self.features.dropped
            # the zones held again: the clean-up may drop a keep-in zone's island
            out.append(self.grid.hold(cleaned, e, self.designs.gap))
        return self._separated(out, order)
