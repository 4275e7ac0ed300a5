"""The fabricable design in the loop: ``design.min_feature_mm``, ``design.min_area_mm2``
and the wiring of every island, held by every trial design, and the record of a design's
features in the mask's configuration (``result.json["features"]``).

How (docs/decisions.md): after the step and the reinitialisation, every trial design is
opened and closed by half the minimum feature (in the reference configuration of the
grid), its islands and holes smaller than the minimum area removed and filled, its
islands that touch no terminal dropped (with none wired, the largest first joined to its
nearest terminal by a strip: ``levelset.features.clean``), and the area the
step's projection held restored by a constant shift. The trial is then evaluated as it
is, so the acceptance test, the history and the best design all see the cleaned design:
no feature below the minimum ever enters the records.
"""

from __future__ import annotations

import numpy as np

from dea_fenicsx import levelset
from dea_fenicsx.cases import terminal_distance
from dea_fenicsx.config import Config
from dea_fenicsx.levelset import features


class FeatureFilter:
    """The clean-up of ``cfg``'s designs on ``grid`` (settings and the terminals' distance
    field, computed once)."""

    def __init__(self, cfg: Config, grid: levelset.Grid) -> None:
        self.cfg = cfg
        self.grid = grid
        self.radius = cfg.feature_radius
        self.min_area = cfg.reference_min_area
        # the terminals' distance: reported always, enforced with the wiring on
        self.distance = terminal_distance(cfg, grid)
        self.terminal = self.distance if cfg.wiring else None
        self.dropped = 0.0  # the unwired area (m^2) the last ``apply`` dropped

    @property
    def active(self) -> bool:
        """Whether anything is held (all of it off: the designs are left alone)."""
        return self.radius > 0.0 or self.min_area > 0.0 or self.terminal is not None

    def terminal_for(self, electrode: int) -> np.ndarray | None:
        """The wiring's terminal distance for ``electrode`` in the loop: the terminals', and
        0 on the electrode's own keep-in zones (``Grid.forced``), so that an island holding
        one is kept. The zone's bound puts it back anyway: dropping it made the trial's area
        jump by the zone's (the positioner with pads off the frame, 5 % above its f). The
        mask's check still counts such an island unwired (``record``)."""
        if self.terminal is None:
            return None
        grid = self.grid
        own = [b for b, k in zip(grid.forced, grid.forced_for, strict=True) if k in (-1, electrode)]
        if not own:
            return self.terminal
        return np.where(np.any([b > 0.0 for b in own], axis=0), 0.0, self.terminal)

    def apply(
        self,
        phi: np.ndarray,
        area: float,
        tol: float,
        signed: bool = False,
        electrode: int = 0,
        rejoin: bool = False,
    ) -> np.ndarray:
        """``phi`` of ``electrode`` cleaned; where that changed it, its sharp area (m^2)
        brought back to ``area`` within ``tol`` (a constant shift of the signed distance). A
        design the clean-up leaves alone is returned as it is (no shift: shifting at every
        iteration made designs zigzag, see ``TrialStep._reinitialized``). ``signed``:
        ``phi`` has just been reinitialised (the opening skips its own first
        reinitialisation); ``rejoin``: unwired islands are joined to the nearest wired
        island or terminal, not dropped (``levelset.features.clean``). ``dropped`` is then
        the area (m^2) of the unwired islands this clean-up dropped."""
        terminal = self.terminal_for(electrode)
        record: dict = {}
        out = features.clean(
            phi, self.grid, self.radius, self.min_area, terminal, signed, rejoin, record
        )
        self.dropped = record.get("unwired_dropped", 0.0)
        for _ in range(3):
            if out is phi or abs(levelset.exact_area(out, self.grid) - area) <= tol:
                break
            # removing an island or filling a hole moves the area by more than the
            # reinitialisation's drift: the shift may have to reach several spacings
            # to far below ``tol``: where the secant search stops within its tolerance
            # must not depend on round-off (a resumed run, solved cold, reproduces it)
            out = levelset.shift_to_area(out, self.grid, area, 1e-6 * tol, reach=8.0)
            # the shift may take a hole or an island below the minimum area again
            again = features.clean(out, self.grid, 0.0, self.min_area, terminal)
            if again is out:
                break
            out = again
        return out

    def record(self, phi: np.ndarray) -> dict:
        """The features of one electrode in the configuration of ``min_feature_mm`` (mm,
        mm^2): islands, holes, the smallest of each, the unwired islands, and the area that
        opening and closing by half the minimum feature would change. The unwired islands
        are counted with the wiring off too (against the same terminals)."""
        m = features.measure(phi, self.grid, self.distance, self.radius)
        lx, ly = self.cfg.stretches
        pre = self.cfg.feature_configuration == "prestretched"
        to_mm2 = (lx * ly if pre else 1.0) * 1e6
        return {
            "configuration": self.cfg.feature_configuration,
            "min_feature_mm": self.cfg.min_feature * 1e3,
            "min_area_mm2": self.cfg.min_area * 1e6,
            "islands": m["islands"],
            "smallest_island_mm2": m["smallest_island"] * to_mm2,
            "holes": m["holes"],
            "smallest_hole_mm2": m["smallest_hole"] * to_mm2,
            "wiring_enforced": self.terminal is not None,
            "unwired_islands": m["unwired_islands"],
            "unwired_area_mm2": m["unwired_area"] * to_mm2,
            "narrow_area_mm2": m["narrow_area"] * to_mm2,
        }
