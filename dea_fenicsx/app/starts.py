"""The starts of a multi-start run (``optimization.starts``): their initial designs and
which finished start is the best (``app.run`` optimises each in ``starts/<i>``)."""

from __future__ import annotations

import numpy as np

from dea_fenicsx.cases import intuitive_same_area
from dea_fenicsx.config import Config
from dea_fenicsx.optim.analysis import Problem

#: Hole lattices (holes per row = per column) of the further starts, in the order tried.
START_DENSITIES = (4, 6, 10, 12, 5, 7, 9, 11, 3, 13, 14, 15, 16, 2, *range(17, 65))

#: ``design.feature_continuation`` of the coarse-first start (Case III: the slits of the
#: holes start close, four clean trapezoids; Case I loses its corner strips with it)
COARSE_START = 8.0

#: A start: its label, its initial design (None: the configured one) and its
#: ``design.feature_continuation``.
Start = tuple[str, np.ndarray | None, float]


def start_designs(cfg: Config, problem: Problem, count: int) -> list[Start]:
    """The initial designs of a multi-start run: (label, phi0, continuation), phi0 None =
    the default.

    Start 0 is the configured holes lattice, start 1 the intuitive design moved to the area
    fraction f (``cases.intuitive_same_area``; the intuitive design itself for a ``full``
    one), start 2 (with a minimum feature and no continuation of its own) the holes
    lattice again with a coarse first phase (``COARSE_START`` times the minimum feature),
    then hole lattices of other densities (``START_DENSITIES``) whose configuration
    passes the checks (the holes at least one grid spacing wide, not merging).
    """
    from dea_fenicsx.config import ConfigError, replace
    from dea_fenicsx.optim import initial_design

    opt, own = cfg.optimization, cfg.feature_continuation
    lattice = f"holes {opt['holes_x']} x {opt['holes_y']}"
    designs: list[Start] = [(lattice, None, own)]
    if count > 1:
        try:
            same = intuitive_same_area(cfg, problem.grid)
            designs.append(("intuitive (same area)", same, own))
        except ValueError:
            designs.append(("intuitive", problem.intuitive(), own))
    if count > 2 and cfg.min_feature > 0.0 and own == 1.0:
        try:
            replace(cfg, feature_continuation=COARSE_START)
            designs.append((f"{lattice}, coarse first (x {COARSE_START:g})", None, COARSE_START))
        except ConfigError:
            pass  # the coarse feature would not fit the membrane
    for n in START_DENSITIES:
        if len(designs) >= count:
            break
        if (n, n) == (opt["holes_x"], opt["holes_y"]):
            continue
        try:
            c = replace(cfg, optimization={**opt, "holes_x": n, "holes_y": n})
        except ConfigError:
            continue
        designs.append((f"holes {n} x {n}", initial_design(c, problem.grid), own))
    return designs[:count]


def best_start(summaries: list[dict], ran: list[int]) -> int:
    """The best of the starts ``ran`` (indices into ``summaries``, each start's summary):
    the largest sharp objective (conforming mesh), or the largest smoothed one when no
    start has a sharp value (without verification, or every conforming solve failed)."""
    sharp = [i for i in ran if summaries[i]["objective_sharp_mm"] is not None]
    if sharp:
        return max(sharp, key=lambda i: summaries[i]["objective_sharp_mm"])
    return max(ran, key=lambda i: summaries[i]["objective_mm"])
