r"""Several electrodes on one grid: no overlap, and an insulating gap between them.

With level sets :math:`\phi_i` that are 1-Lipschitz (signed distances, positive inside),
electrodes :math:`i \ne j` are at least :math:`g` apart wherever

.. math:: \phi_i + \phi_j \le -g,

since a point of electrode :math:`i` then has :math:`\phi_j \le -g`, and no point of
electrode :math:`j` (:math:`\phi_j \ge 0`) lies within :math:`g` of it. Both operations here
only lower level sets, keep them 1-Lipschitz (a minimum of 1-Lipschitz functions, and the
half difference of two) and make the inequality hold at every grid node, hence on the
bilinear interpolant's edges:

* :func:`exclude`: ``phi_i <- min(phi_i, -g - phi_j)`` over the others ``j``: electrode
  ``i`` keeps out of the others as they are (the optimiser's non-penetration, each move in
  turn);
* :func:`separate`: for each pair, where they conflict, both lowered by half the excess
  (``phi_i <- (phi_i - phi_j - g) / 2``): the overlap split along its bisector with the gap
  in between (the intuitive designs of crossing strips).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def exclude(phi: np.ndarray, others: Sequence[np.ndarray], gap: float) -> np.ndarray:
    """``phi`` kept at least ``gap`` (m) away from the electrodes ``others``."""
    out = phi
    for other in others:
        out = np.minimum(out, -gap - other)
    return out


def separate(phis: Sequence[np.ndarray], gap: float) -> list[np.ndarray]:
    """Level sets whose electrodes keep ``gap`` (m) between every pair, conflicts split
    evenly."""
    out = [np.array(p, dtype=float, copy=True) for p in phis]
    for i in range(len(out)):
        for j in range(i + 1, len(out)):
            excess = np.maximum(0.5 * (out[i] + out[j] + gap), 0.0)
            out[i] -= excess
            out[j] -= excess
    return out


def min_gap(phis: Sequence[np.ndarray]) -> float:
    """The smallest ``-(phi_i + phi_j)`` over the nodes and pairs (``inf`` for one): the
    gap the level sets guarantee (if 1-Lipschitz)."""
    gaps = [
        float(np.min(-(phis[i] + phis[j])))
        for i in range(len(phis))
        for j in range(i + 1, len(phis))
    ]
    return min(gaps, default=np.inf)
