r"""Level-set optimisation of the electrode pattern (paper Section IV, eq. 14-18).

Minimise :math:`J = -\sum_i T_i\cdot(u(p_i) - u_{pre}(p_i))` subject to the state equation
and :math:`|\Omega| = f|D|`. With the scaled objective :math:`\tilde J = J/|J_0|` and the
scaled constraint :math:`c = (|\Omega| - f|D|)/|D|`, each iteration

1. solves the state for the current level set (warm start from the previous iterate),
2. evaluates :math:`L = \tilde J + \lambda c + \tfrac{\xi}{2} c^2` and its exact grid
   gradient (adjoint for :math:`\tilde J`, smoothed Heaviside for the area),
3. rejects the step and retries with half the move if the state failed or :math:`L` rose
   by more than ``reject_tol``; otherwise updates :math:`\lambda_{k+1} = \lambda_k + \xi_k c_k`,
   :math:`\xi_{k+1} = \min(\gamma\xi_k, \xi_{max})` (eq. 18),
4. moves the level set by the Hamilton-Jacobi equation with the normal velocity
   :math:`V_n = -\partial L/\partial\phi` (a descent direction), extended off the interface,
   and reinitialises it every ``reinit_every`` iterations.

Stops after ``max_iter`` iterations, or once ``min_iter`` are done, the relative change of
J stayed below ``rel_tol`` over the last 5 iterations and the area fraction is within 1 %
of f. Every iteration writes a checkpoint atomically; ``resume`` continues from it.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dea_fenicsx import checkpoint, levelset
from dea_fenicsx.adjoint import Adjoint
from dea_fenicsx.analysis import Problem
from dea_fenicsx.config import Config
from dea_fenicsx.state import SolverDivergedError

HISTORY_FIELDS = (
    "iteration",
    "objective_mm",
    "area_fraction",
    "lagrange_multiplier",
    "penalty",
    "snes_iterations",
    "step_s",
)
STALL_WINDOW = 5
CHECKPOINT = "checkpoint.npz"
#: Reasons after which a resumed run does not iterate again.
FINAL_REASONS = ("converged", "too many rejected steps")


#: Settings that may change between a run and its resume (they only decide when to stop).
RESUMABLE_CHANGES = ("max_iter", "min_iter", "rel_tol")


class CheckpointError(ValueError):
    """``checkpoint.npz`` cannot be resumed from (unreadable, or another grid or case)."""


def config_fingerprint(cfg: Config) -> dict:
    """The configuration as JSON-able data, without the settings a resume may change."""
    data = json.loads(json.dumps(dataclasses.asdict(cfg), default=list))
    for key in RESUMABLE_CHANGES:
        data["optimization"].pop(key, None)
    return data


@dataclass
class OptimizationResult:
    """What an optimisation returns."""

    phi: np.ndarray
    grid: levelset.Grid
    history: list[dict] = field(default_factory=list)
    converged: bool = False
    reason: str = ""
    snapshots: list[np.ndarray] = field(default_factory=list)
    intuitive: dict | None = None
    rejected: int = 0  # rejected steps (failed state solve, non-finite values, L rose)
    best_iteration: int = -1  # iteration of the best design meeting the area constraint
    best_phi: np.ndarray | None = None
    best_objective_mm: float = -np.inf

    def keep_if_best(self, row: dict, phi: np.ndarray, area_fraction: float) -> None:
        """Remember ``phi`` if it meets the area within 1 % of f and beats the best so far."""
        feasible = abs(row["area_fraction"] - area_fraction) <= 0.01 * area_fraction
        if feasible and row["objective_mm"] > self.best_objective_mm:
            self.best_iteration = row["iteration"]
            self.best_phi = phi.copy()
            self.best_objective_mm = row["objective_mm"]

    def final_design(self, last: np.ndarray) -> np.ndarray:
        """The best feasible design if there is one, else ``last`` (the last accepted)."""
        return self.best_phi if self.best_phi is not None else last

    @property
    def iterations(self) -> int:
        """Accepted iterations."""
        return len(self.history)


def initial_design(cfg: Config, grid: levelset.Grid) -> np.ndarray:
    """Fig. 4d: a regular array of small holes in the electrode (or of small electrode disks).

    With ``hole_radius_mm = 0`` the radius is chosen so that the initial area fraction is
    f (capped below touching), which leaves the optimiser to rearrange, not to resize.
    """
    opt = cfg.optimization
    nx, ny = opt["holes_x"], opt["holes_y"]
    count = nx * ny
    disks = opt["initial"] == "circles"
    radius = opt["hole_radius_mm"] * 1e-3
    if radius == 0.0:
        covered = cfg.area_fraction if disks else 1 - cfg.area_fraction
        radius = np.sqrt(covered * cfg.side**2 / (count * np.pi))
        radius = min(radius, 0.45 * cfg.side / max(nx, ny))
    if not disks:
        return levelset.holes(grid, nx, ny, radius)
    cx = -cfg.half + (np.arange(nx) + 0.5) * cfg.side / nx
    cy = -cfg.half + (np.arange(ny) + 0.5) * cfg.side / ny
    centers = np.array([(x, y) for y in cy for x in cx])
    return levelset.circles(grid, centers, radius)


def history_csv(history: list[dict]) -> str:
    """The history as CSV text (the columns of ``HISTORY_FIELDS``)."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=HISTORY_FIELDS, lineterminator="\n")
    writer.writeheader()
    for row in history:
        writer.writerow({k: row[k] for k in HISTORY_FIELDS})
    return buf.getvalue()


class Optimizer:
    """The optimisation loop on a compiled ``Problem``."""

    def __init__(self, problem: Problem) -> None:
        self.problem = problem
        self.cfg = problem.cfg
        self.grid = problem.grid
        self.adjoint = Adjoint(problem.state)
        self._writer = checkpoint.BackgroundWriter()
        self.domain_area = self.cfg.side**2
        self.scale: float | None = None

    def _evaluate(self, phi: np.ndarray, jref: float):
        """Objective (m), area fraction, scaled constraint and the two grid gradients."""
        eps = self.cfg.smoothing
        J = self.problem.state.objective()
        frac = levelset.smoothed_area(phi, self.grid, eps) / self.domain_area
        gJ = self.adjoint.grid_gradient(self.problem.transfer) / jref
        gA = levelset.smoothed_area_gradient(phi, self.grid, eps) / self.domain_area
        return J, frac, frac - self.cfg.area_fraction, gJ, gA

    def velocity(self, phi: np.ndarray, gJ: np.ndarray, lam: float, xi: float, c: float):
        """Normal velocity ``V_n = -(j / j_0 + lam + xi c)``, normalised to ``max |V_n| = 1``.

        ``j`` is the shape-gradient density of the scaled objective on the interface, read
        off the exact grid gradient as ``dJ/dphi_ij / (dA/dphi_ij)`` (the area's density is
        1) and extended along the normals; ``j_0`` is a fixed scale (95th percentile of
        ``|j|`` at the first iteration), so that ``lam`` and ``xi`` are dimensionless. The
        normalisation makes the fastest boundary point move by the step (``move``), also
        where the sensitivities are small; the step is halved on rejected iterations, which
        is what slows the motion down near the optimum.
        """
        dA = levelset.smoothed_area_gradient(phi, self.grid, self.cfg.smoothing)
        band = dA > 0.25 * dA.max()
        j = np.where(band, gJ / np.where(band, dA, 1.0), 0.0) * self.domain_area
        if self.scale is None:
            # floor: below 1e-3 (0.1 % of J per unit area fraction) there is no usable
            # sensitivity (e.g. an interface band finer than the mesh), and L would be noise
            self.scale = max(float(np.percentile(np.abs(j[band]), 95)), 1e-3)
        j = levelset.extend_velocity(j / self.scale, phi, self.grid, band=band)
        vn = -(j + lam + xi * c)
        vmax = np.abs(vn).max()
        return vn / vmax if vmax > 0 else vn

    def lagrangian(self, J: float, c: float, lam: float, xi: float, jref: float) -> float:
        """``L = J / (|J_ref| j_0) + lam c + xi/2 c^2``, whose descent direction is ``velocity``."""
        return J / (jref * self.scale) + lam * c + 0.5 * xi * c * c

    def move(self, phi: np.ndarray, vn: np.ndarray, step: float) -> np.ndarray:
        """Advance the level set for a pseudo-time ``step``: a point moves by ``|V_n| step``.

        The sub-steps respect the CFL number (``|V_n| <= 1``).
        """
        opt = self.cfg.optimization
        h = min(self.grid.dx, self.grid.dy)
        substeps = max(opt["substeps"], int(np.ceil(step / (opt["cfl"] * h))))
        return levelset.evolve(phi, vn, self.grid, steps=substeps, dt=step / substeps)

    def run(
        self,
        phi0: np.ndarray | None = None,
        out: Path | None = None,
        resume: bool = False,
        max_iter: int | None = None,
        callback: Callable[[dict], None] | None = None,
        snapshot_every: int = 5,
    ) -> OptimizationResult:
        """Optimise from ``phi0`` (default: the holes pattern) and return the history.

        Args:
            phi0: Initial level set on the grid.
            out: Folder for ``checkpoint.npz``; rank 0 writes it atomically every iteration.
            resume: Continue from ``out/checkpoint.npz`` if it exists.
            max_iter: Override of ``optimization.max_iter``.
            callback: Called with each accepted history row (e.g. a progress bar).
            snapshot_every: Keep the level set every k iterations (animation).
        """
        opt = self.cfg.optimization
        max_iter = opt["max_iter"] if max_iter is None else max_iter
        comm = self.problem.state.comm
        phi = initial_design(self.cfg, self.grid) if phi0 is None else phi0.copy()
        lam, xi, step0 = opt["lagrange_init"], opt["penalty_init"], opt["step_mm"] * 1e-3
        step, rejections, jref = step0, 0, None
        result = OptimizationResult(phi=phi, grid=self.grid)
        ckpt = Path(out) / CHECKPOINT if out is not None else None
        data = None
        if resume and ckpt is not None and ckpt.exists():
            data = self._read_checkpoint(ckpt)
            phi = data["phi"]
            lam, xi, step, jref = (float(data[k]) for k in ("lam", "xi", "step", "jref"))
            rejections = int(data["rejections"])
            for values in data["history"]:
                row = dict(zip(HISTORY_FIELDS, values.tolist(), strict=True))
                row["iteration"] = int(row["iteration"])
                row["snes_iterations"] = int(row["snes_iterations"])
                result.history.append(row)
            result.snapshots = list(data["snapshots"])
            result.rejected = int(data.get("rejected", 0))
            if int(data.get("best_iteration", -1)) >= 0:
                result.best_iteration = int(data["best_iteration"])
                result.best_phi = data["best_phi"]
                result.best_objective_mm = float(data["best_objective_mm"])
        if jref is None:
            # J is scaled by the intuitive design's objective: L then reads "relative to the
            # intuitive design", whatever the initial pattern (symmetric holes give J = 0)
            t0 = time.perf_counter()
            try:
                info = self.problem.solve(self.problem.intuitive())
            except SolverDivergedError as err:
                err.args = (f"{err} (intuitive design, the reference of the objective)",)
                raise
            result.intuitive = self.problem.record(
                self.problem.intuitive(), "intuitive", info, time.perf_counter() - t0
            )
            jref = max(abs(self.problem.state.objective()), 1e-9)
        prev = None  # (phi, L, V_n, lam, xi) of the last accepted iterate
        if data is not None and "prev_phi" in data:
            prev = (data["prev_phi"], float(data["prev_L"]), data["prev_v"], *data["prev_lx"])
            self.scale = float(data["scale"])
            if str(data.get("reason", "")) in FINAL_REASONS:
                # a finished run: nothing to continue, the result is the last accepted design
                result.reason = str(data["reason"])
                result.converged = result.reason == "converged"
                result.phi = result.final_design(prev[0])
                return result
        t_iter = time.perf_counter()
        while len(result.history) < max_iter:
            k = len(result.history)
            failure = None
            try:
                info = self.problem.solve(phi)
                ok = True
            except SolverDivergedError as err:
                ok, failure = False, err
            if ok:
                J, frac, c, gJ, _ = self._evaluate(phi, jref)
                # a NaN or Inf (e.g. from a singular tangent) is a failed step, never a value
                ok = bool(np.isfinite(J) and np.isfinite(frac) and np.all(np.isfinite(gJ)))
                if not ok:
                    failure = SolverDivergedError(
                        self.problem.state.voltage,
                        self.problem.state.voltage,
                        "non-finite objective or gradient",
                        int(info.snes_iterations),
                    )
            if ok and prev is not None:
                L_check = self.lagrangian(J, c, prev[3], prev[4], jref)
                # tolerance relative to |L|, but not below the intuitive design's scaled
                # objective (1 / j_0): L itself can pass through zero
                tol = opt["reject_tol"] * max(abs(prev[1]), 1.0 / self.scale)
                ok = bool(np.isfinite(L_check)) and L_check <= prev[1] + tol
            if not ok:
                if prev is None:
                    # nothing accepted yet: no design to fall back on
                    failure.args = (f"{failure} (initial design, iteration {k})",)
                    raise failure
                rejections += 1
                result.rejected += 1
                if rejections > opt["max_rejections"]:
                    result.reason = "too many rejected steps"
                    phi = prev[0]
                    break
                step *= 0.5
                phi = self.move(prev[0], prev[2], step)
                continue
            rejections = 0
            step = min(step * 1.25, step0)
            row = {
                "iteration": k,
                "objective_mm": -J * 1e3,
                "area_fraction": frac,
                "lagrange_multiplier": lam,
                "penalty": xi,
                "snes_iterations": int(info.snes_iterations),
                "step_s": time.perf_counter() - t_iter,
            }
            t_iter = time.perf_counter()
            result.history.append(row)
            if callback is not None:
                callback(row)
            if k % snapshot_every == 0:
                result.snapshots.append(phi.copy())
            result.keep_if_best(row, phi, self.cfg.area_fraction)
            vn = self.velocity(phi, gJ, lam, xi, c)
            prev = (phi, self.lagrangian(J, c, lam, xi, jref), vn, lam, xi)
            if self._converged(result.history, frac):
                result.converged = True
                result.reason = "converged"
                break
            lam = lam + xi * c
            xi = min(xi * opt["penalty_growth"], opt["penalty_max"])
            phi = self.move(phi, vn, step)
            if (k + 1) % opt["reinit_every"] == 0:
                phi = levelset.reinitialize(phi, self.grid)
            if ckpt is not None and comm.rank == 0:
                # written while the next iteration runs (fsync of a growing archive)
                self._checkpoint(
                    ckpt, phi, lam, xi, step, jref, rejections, result, prev, background=True
                )
        else:
            result.reason = "maximum iterations"
        # the result is the best design that meets the area constraint (the augmented
        # Lagrangian can still oscillate late in a run), else the last accepted one; the
        # checkpoint keeps the loop state (the next design to evaluate), so that a resume
        # with a larger max_iter carries on
        result.phi = result.final_design(prev[0] if prev is not None else phi)
        if ckpt is not None and comm.rank == 0:
            self._checkpoint(ckpt, phi, lam, xi, step, jref or 1.0, rejections, result, prev)
        return result

    def _read_checkpoint(self, path: Path) -> dict[str, np.ndarray]:
        """The checkpoint's arrays, checked against this problem.

        Raises:
            CheckpointError: unreadable, incomplete, non-finite, or from another grid.
        """
        try:
            data = checkpoint.read_npz(path)
        except (OSError, ValueError, EOFError) as err:
            raise CheckpointError(
                f"{path}: cannot be read ({err}); start again without --resume"
            ) from err
        missing = [
            k
            for k in ("phi", "lam", "xi", "step", "jref", "rejections", "history", "snapshots")
            if k not in data
        ]
        if missing:
            raise CheckpointError(f"{path}: incomplete, missing {missing}")
        if data["phi"].shape != self.grid.shape:
            raise CheckpointError(
                f"{path}: level set of shape {data['phi'].shape} does not match the grid "
                f"{self.grid.shape} of this configuration (levelset.grid = {self.cfg.grid_n}); "
                "resume with the configuration of the run or use another --out"
            )
        if data["history"].ndim != 2 or data["history"].shape[1] != len(HISTORY_FIELDS):
            raise CheckpointError(
                f"{path}: history has {data['history'].shape}, expected (n, {len(HISTORY_FIELDS)})"
            )
        for key, value in data.items():
            if value.dtype.kind == "f" and not np.all(np.isfinite(value)):
                raise CheckpointError(f"{path}: '{key}' contains NaN or Inf")
        if "config" in data:
            then, now = json.loads(str(data["config"])), config_fingerprint(self.cfg)
            changed = sorted(k for k in set(then) | set(now) if then.get(k) != now.get(k))
            if changed:
                raise CheckpointError(
                    f"{path}: written with another configuration (differences in "
                    f"{', '.join(changed)}); resume with the configuration and options of the "
                    "run, or start again without --resume"
                )
        return data

    def _converged(self, history: list[dict], frac: float) -> bool:
        opt = self.cfg.optimization
        if len(history) < max(opt["min_iter"], STALL_WINDOW + 1):
            return False
        J = np.array([r["objective_mm"] for r in history[-STALL_WINDOW - 1 :]])
        change = np.abs(np.diff(J)) / np.maximum(np.abs(J[1:]), 1e-30)
        area_ok = abs(frac - self.cfg.area_fraction) <= 0.01 * self.cfg.area_fraction
        return bool(np.all(change < opt["rel_tol"]) and area_ok)

    def _checkpoint(
        self, path, phi, lam, xi, step, jref, rejections, result, prev, background=False
    ) -> None:
        """Write the loop state to ``path`` (atomically); ``background``: in a thread, else
        after any pending write, before returning."""
        extra = {}
        if prev is not None:
            extra = {
                "prev_phi": prev[0],
                "prev_L": np.float64(prev[1]),
                "prev_v": prev[2],
                "scale": np.float64(self.scale),
                "prev_lx": np.array(prev[3:5], dtype=float),
            }
        hist = np.array([[r[k] for k in HISTORY_FIELDS] for r in result.history], dtype=float)
        self._writer.write_npz(
            path,
            phi=phi,
            lam=np.float64(lam),
            xi=np.float64(xi),
            step=np.float64(step),
            jref=np.float64(jref),
            rejections=np.int64(rejections),
            history=hist.reshape(-1, len(HISTORY_FIELDS)),
            snapshots=np.array(result.snapshots).reshape(-1, *phi.shape),
            rejected=np.int64(result.rejected),
            reason=np.array(result.reason),
            best_iteration=np.int64(result.best_iteration),
            best_objective_mm=np.float64(result.best_objective_mm),
            best_phi=result.best_phi if result.best_phi is not None else np.zeros_like(phi),
            config=np.array(json.dumps(config_fingerprint(self.cfg), sort_keys=True)),
            **extra,
        )
        if not background:
            self._writer.wait()


def optimize(cfg: Config, **kwargs) -> OptimizationResult:
    """Build the problem for ``cfg`` and run the optimiser (see ``Optimizer.run``)."""
    return Optimizer(Problem.build(cfg)).run(**kwargs)
