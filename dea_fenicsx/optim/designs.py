"""What the optimiser's electrodes are: how many, the area each holds, the gap between
them, the initial and the intuitive designs, and how a design is seen outside the loop.

The loop works on a list of level sets, one per electrode (``loopstate``). A config
without ``[[electrodes]]`` is one electrode: its design is one ``(ny, nx)`` array outside
the loop, its history has no per-electrode columns, its initial design is the holes
pattern (``optimization.initial``). With ``[[electrodes]]`` the designs are stacked
``(n, ny, nx)``, the initial design is the intuitive one, and each history row has
``area_<name>`` per electrode. This is the one place where the two differ in the loop; the
objective (``objective``) is the other part chosen by the config.
"""

from __future__ import annotations

import numpy as np

from dea_fenicsx import levelset
from dea_fenicsx.cases import design_gap, intuitive_electrodes, intuitive_levelset
from dea_fenicsx.config import Config
from dea_fenicsx.optim.history import initial_design


class Designs:
    """The electrodes of a config on ``grid``."""

    def __init__(self, cfg: Config, grid: levelset.Grid, stretch: float | None = None) -> None:
        """``stretch``: what closes a reference gap (``Problem.gap_stretch``)."""
        self.cfg = cfg
        self.grid = grid
        self.several = bool(cfg.electrodes)
        self.stretch = stretch
        if self.several:
            self.fractions = [e.area_fraction for e in cfg.electrodes]
            self.gap = design_gap(cfg, grid, stretch)
        else:
            self.fractions = [cfg.area_fraction]
            self.gap = 0.0  # no other electrode to keep away from
        self.n = len(self.fractions)

    def outside(self, phis: list[np.ndarray]) -> np.ndarray:
        """The design as the program sees it: one array, or the electrodes stacked."""
        return np.stack(phis) if self.several else phis[0]

    def inside(self, phi: np.ndarray) -> list[np.ndarray]:
        """The list of level sets of a design seen ``outside``."""
        return list(np.asarray(phi, dtype=float)) if self.several else [phi]

    def initial(self, phi0: np.ndarray | None) -> list[np.ndarray]:
        """The first design: ``phi0`` if given, else the holes pattern (one electrode) or the
        intuitive designs (several)."""
        if phi0 is not None:
            phis = self.inside(np.array(phi0, dtype=float))
        elif self.several:
            phis = list(np.stack(intuitive_electrodes(self.cfg, self.grid, stretch=self.stretch)))
        else:
            phis = [initial_design(self.cfg, self.grid)]
        # the loop's level sets are held by the zones from the start (``Grid.hold``)
        return [self.grid.hold(p, e, self.gap) for e, p in enumerate(phis)]

    def intuitive(self) -> np.ndarray:
        """The intuitive design, as seen ``outside``."""
        if self.several:
            return np.stack(intuitive_electrodes(self.cfg, self.grid, stretch=self.stretch))
        return intuitive_levelset(self.cfg, self.grid.X, self.grid.Y)

    def columns(self, fracs: list[float], lams) -> dict[str, float]:
        """The history's per-electrode columns (several electrodes): each one's area
        fraction ``area_<name>`` and area multiplier ``multiplier_<name>``
        (``lagrange_multiplier`` is the first electrode's)."""
        if not self.several:
            return {}
        names = [e.name for e in self.cfg.electrodes]
        return {
            **{f"area_{n}": f for n, f in zip(names, fracs, strict=True)},
            **{f"multiplier_{n}": float(m) for n, m in zip(names, lams, strict=True)},
        }

    def within(self, fracs: list[float]) -> bool:
        """Whether every electrode holds its own area within ``area_tol`` (the total is
        checked by ``area_ok``; with one electrode that is the whole check)."""
        tol = self.cfg.optimization["area_tol"]
        return not self.several or all(
            abs(f - t) <= tol * t for f, t in zip(fracs, self.fractions, strict=True)
        )
