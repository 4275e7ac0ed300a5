"""Coarse to fine (``optimization.levels``): one ``Optimizer`` run per level.

Each level is its own problem (mesh ``n`` elements per side, level-set grid ``2 n + 1``;
``config.levels.level_config``). A coarser level stops by a looser rule (``rel_tol``
times 2 and ``stop_window`` halved per finer level below it); its best design is
resampled bilinearly to the next grid and reinitialised to a signed distance there, and
the next level starts from it with the area multiplier, the density scale it is in units
of and the step (capped by
``step_mm``) of the last accepted iterate. The finest level is the configured problem with
its own phases, so its result is what the run returns: its design, reason, best iterate;
the history of every level before it comes first, numbered on, with the mesh size of each
row's level in a ``level`` column. A level after the first improves or confirms the
design it starts from (``StopRule.carried``): no ``min_iter``, and a stall in its first
phase ends it once its rows so far have settled (the restarts from the full step explore
at the coarser level's scale).

Checkpoints: a coarser level keeps its own in ``out/levels/<n>/`` (with its live
``history.csv``), the finest the run's ``out/checkpoint.npz``. A resume runs the levels
in turn with ``resume``: a finished level returns its result from its checkpoint at once
(the design and the carried multiplier and step are read from it), an interrupted one
continues, and the first level without a checkpoint starts from the carried design.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from dea_fenicsx import levelset
from dea_fenicsx.config import Config, levels, replace
from dea_fenicsx.optim.analysis import Problem
from dea_fenicsx.optim.history import OptimizationResult
from dea_fenicsx.optim.loopstate import Carry
from dea_fenicsx.optim.optimizer import Callback, Optimizer

LEVELS_DIR = "levels"

Builder = Callable[[Config], Optimizer]


def folder(out: Path, n: int) -> Path:
    """The run folder of the coarser level with mesh size ``n`` in the run folder ``out``."""
    return Path(out) / LEVELS_DIR / str(n)


def carried(result: OptimizationResult, grid: levelset.Grid, gap: float = 0.0) -> np.ndarray:
    """A level's result design on the next level's ``grid``: each electrode resampled
    bilinearly and reinitialised (a signed distance on the finer grid, as the step
    expects), cut to the membrane; several electrodes (stacked) kept ``gap`` (m, the finer
    level's ``Designs.gap``) apart again, which the resampling moved by round-off."""
    phis = [
        grid.confine(levelset.reinitialize(levelset.resample(result.grid, phi, grid), grid))
        for phi in _electrodes(result.phi)
    ]
    if np.ndim(result.phi) == 2:
        return phis[0]
    return np.stack(levelset.separate(phis, gap))


def _electrodes(phi: np.ndarray) -> list[np.ndarray]:
    """The level sets of a design: one ``(ny, nx)`` array, or several stacked."""
    return [phi] if np.ndim(phi) == 2 else list(phi)


def _resampled(grid_from: levelset.Grid, phi: np.ndarray, grid_to: levelset.Grid) -> np.ndarray:
    """A design (one level set or several stacked) resampled onto ``grid_to``."""
    out = [levelset.resample(grid_from, p, grid_to) for p in _electrodes(phi)]
    return out[0] if np.ndim(phi) == 2 else np.stack(out)


def run(
    final: Optimizer,
    build: Builder,
    phi0: np.ndarray | None = None,
    out: Path | None = None,
    resume: bool = False,
    max_iter: int | None = None,
    callback: Callback | None = None,
    **kwargs,
) -> OptimizationResult:
    """Optimise level by level (``final.run`` alone without ``optimization.levels``).

    Args:
        final: The optimiser of the finest level (the configuration's own problem).
        build: The optimiser of a coarser level's configuration (``level_config``).
        phi0: The initial design on the finest grid (default: the configured one at the
            first level).
        out: The run folder (None: no checkpoints).
        resume: Continue from the levels' checkpoints.
        max_iter: Override of ``optimization.max_iter``, at every level.
        callback: As ``Optimizer.run``'s, with each row numbered on over the levels and
            its ``level``.
        **kwargs: ``Optimizer.run``'s other arguments (``snapshot_every``, ``should_stop``).

    Returns:
        The finest level's result, with every level's history and snapshots (on the
        finest grid) and ``levels``: per level ``n``, ``grid``, ``iterations``, ``reason``
        and ``wall_s``. Interrupted at a coarser level: that level's design on the finest
        grid, no best design.
    """
    sizes = final.cfg.optimization["levels"]
    if not sizes:
        return final.run(phi0, out, resume, max_iter, callback, **kwargs)
    records = _Records()
    previous = None if phi0 is None else OptimizationResult(phi=phi0, grid=final.grid)
    carry: Carry | None = None
    args = {"resume": resume, "max_iter": max_iter, **kwargs}
    for i, n in enumerate(sizes[:-1]):
        opt = build(replace(levels.level_config(final.cfg, i)))
        where = None if out is None else folder(out, n)
        result = records.run(opt, n, previous, carry, where, callback, args)
        if result.reason == "interrupted":
            result.phi = carried(result, final.grid, final.designs.gap)
            result.grid = final.grid
            result.best_iteration, result.best_phi = -1, None
            return records.combined(result, final.grid)
        carry, previous = _carry(opt), result
    result = records.run(final, sizes[-1], previous, carry, out, callback, args)
    return records.combined(result, final.grid)


def _carry(opt: Optimizer) -> Carry | None:
    """The area multipliers of the last accepted iterate of ``opt``'s run, its step, its
    density scale and its objective's scale (None before an accepted iterate). The
    multipliers are in units of the scale: a finer level that took them with a scale of
    its own (the 95th percentile of the density at a settled design, small) would move the
    boundary by noise. The objective's scale (the intuitive design's ``|J|``, 0.1 % apart
    between Case I's 40 x 40 and 160 x 160) spares a finer level the intuitive design's
    solve, the most expensive one of its start."""
    loop = opt.loop
    if loop is None or loop.prev is None:
        return None
    return Carry(loop.prev.lam, loop.step, opt.projection.scale, loop.jref)


class _Records:
    """The records of the levels run so far: history, snapshots, rejections, summary."""

    def __init__(self) -> None:
        self.history: list[dict] = []
        self.snapshots: list[tuple[levelset.Grid, np.ndarray]] = []  # on their grids
        self.snapshot_iterations: list[int] = []  # numbered on over the levels
        self.rejected = 0
        self.summary: list[dict] = []
        self.offset = 0  # the first row of the last level added

    def run(
        self,
        opt: Optimizer,
        n: int,
        previous: OptimizationResult | None,
        carry: Carry | None,
        out: Path | None,
        callback: Callback | None,
        args: dict,
    ) -> OptimizationResult:
        """Run level ``n`` (``opt``) from the ``previous`` level's design (None: the
        configured initial design) with its multipliers and step ``carry``, its checkpoint
        in ``out``; its records added."""
        phi0 = None if previous is None else carried(previous, opt.grid, opt.designs.gap)
        t0 = time.perf_counter()
        numbered = _numbered(callback, len(self.history), n)
        result = opt.run(phi0=phi0, out=out, callback=numbered, carry=carry, **args)
        self.offset = len(self.history)
        self.history += [
            {**row, "iteration": row["iteration"] + self.offset, "level": n}
            for row in result.history
        ]
        self.snapshots += [(result.grid, s) for s in result.snapshots]
        self.snapshot_iterations += [self.offset + k for k in result.snapshot_rows()]
        self.rejected += result.rejected
        self.summary.append(
            {
                "n": n,
                "grid": levels.grid_of(n),
                "iterations": result.iterations,
                "reason": result.reason,
                "wall_s": time.perf_counter() - t0,
            }
        )
        return result

    def combined(self, result: OptimizationResult, finest: levelset.Grid) -> OptimizationResult:
        """The last level's ``result`` with the records of every level (its best
        iteration numbered on, the snapshots on the ``finest`` grid)."""
        result.history = self.history
        result.snapshots = [_resampled(g, s, finest) for g, s in self.snapshots]
        result.snapshot_iterations = self.snapshot_iterations
        result.rejected, result.levels = self.rejected, self.summary
        if result.best_iteration >= 0:
            result.best_iteration += self.offset
        return result


def _numbered(callback: Callback | None, offset: int, n: int) -> Callback | None:
    """``callback`` seeing the rows numbered on from ``offset`` with their level ``n``."""
    if callback is None:
        return None

    def numbered(row: dict, phi: np.ndarray) -> None:
        callback({**row, "iteration": row["iteration"] + offset, "level": n}, phi)

    return numbered


def optimize(cfg: Config, **kwargs) -> OptimizationResult:
    """Build the problem for ``cfg`` and run the optimiser (``Optimizer.run``), level by
    level with ``optimization.levels`` (``run``)."""
    return run(Optimizer(Problem.build(cfg)), lambda c: Optimizer(Problem.build(c)), **kwargs)
