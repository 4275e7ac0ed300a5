"""The optimiser's records: the iteration history (CSV), the result, the checkpoint's
reading (its config fingerprint and its checks; what it holds is ``loopstate``) and the
initial design.
"""

from __future__ import annotations

import csv
import io
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mpi4py import MPI

from dea_fenicsx import levelset
from dea_fenicsx.base import checkpoint
from dea_fenicsx.cases import area_fraction, intuitive_same_area
from dea_fenicsx.config import Config

HISTORY_FIELDS = (
    "iteration",
    "objective_mm",
    "area_fraction",
    "lagrange_multiplier",
    "penalty",
    "move_mm",
    "smoothing_mm",
    "snes_iterations",
    "step_s",
)
CHECKPOINT = "checkpoint.npz"
HISTORY_CSV = "history.csv"
#: Reasons after which a resumed run does not iterate again.
FINAL_REASONS = ("converged", "step below tolerance", "too many rejected steps")
#: Reasons that count as a converged optimisation.
CONVERGED_REASONS = ("converged", "step below tolerance")
#: Settings that may change between a run and its resume (they only decide when to stop).
RESUMABLE_CHANGES = ("max_iter", "min_iter", "rel_tol", "stop_window", "starts")
#: A snapshot of the design every this many iterations (``Optimizer.run``, the animation).
SNAPSHOT_EVERY = 5
#: Loop-state arrays of a checkpoint (besides the history and the snapshots).
LOOP_KEYS = (
    *("phi", "lam", "xi", "step", "jref", "motion", "targets"),
    *("rejections", "stalls", "restarted", "unregularised", "phase", "phase_start", "feasible"),
)


class CheckpointError(ValueError):
    """``checkpoint.npz`` cannot be resumed from (unreadable, or another grid or case)."""


def config_fingerprint(cfg: Config) -> dict:
    """The configuration as JSON-able data, without the settings a resume may change."""
    data = json.loads(json.dumps(cfg.as_dict(), default=list))
    for key in RESUMABLE_CHANGES:
        data["optimization"].pop(key, None)
    return data


#: The TOML key of a ``Config`` field, with the factor and unit that show its SI value in
#: the file's units (messages name keys as the file writes them, not the field names).
FIELD_KEYS = {
    "side": ("membrane.side_mm", 1e3, " mm"),
    "thickness": ("membrane.thickness_mm", 1e3, " mm"),
    "prestretch": ("membrane.prestretch", 1, ""),
    "material": ("material.model", 1, ""),
    "constants": ("material (moduli)", 1, ""),
    "permittivity": ("material.permittivity", 1, " F/m"),
    "voltage": ("loading.voltage_kV", 1e-3, " kV"),
    "voltage_steps": ("loading.voltage_steps", 1, ""),
    "prestretch_steps": ("loading.prestretch_steps", 1, ""),
    "max_halvings": ("loading.max_halvings", 1, ""),
    "mesh_n": ("mesh.n", 1, ""),
    "cell_type": ("mesh.cell_type", 1, ""),
    "structured": ("mesh.structured", 1, ""),
    "degree": ("mesh.degree", 1, ""),
    "diagonal": ("mesh.diagonal", 1, ""),
    "grid_n": ("levelset.grid", 1, ""),
    "smoothing": ("levelset.smoothing_mm", 1e3, " mm"),
    "intuitive": ("design (the intuitive design)", 1, ""),
    "area_fraction": ("optimization.area_fraction", 1, ""),
    "petsc_prefix": ("solver.prefix", 1, ""),
    "backend": ("solver.backend", 1, ""),
    "min_gap": ("design.min_gap_mm", 1e3, " mm"),
    "min_feature": ("design.min_feature_mm", 1e3, " mm"),
    "min_area": ("design.min_area_mm2", 1e6, " mm^2"),
    "zones": ("design.keep_out / design.keep_in", 1, ""),
    "branches": ("material (viscous branches)", 1, ""),
}
#: Fields that hold a table of TOML keys (values in the file's units): their prefix.
TABLE_FIELDS = {"optimization": "optimization.", "strategies": "solver.", "petsc_options": ""}


def _shown(value, scale: float, unit: str) -> str:
    """A scalar in the file's units (``6 kV``); anything else as ``...`` (too long)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return repr(value) if isinstance(value, (str, bool)) else "..."
    return f"{value * scale:g}{unit}"


def config_differences(then: dict, now: dict) -> list[str]:
    """Where two ``config_fingerprint`` records differ, by TOML key with both values in
    the file's units (``loading.voltage_kV 6 kV -> 5 kV``), ``then`` first."""
    out = []
    for key in sorted(set(then) | set(now)):
        a, b = then.get(key), now.get(key)
        if a == b:
            continue
        if key in TABLE_FIELDS and isinstance(a, dict) and isinstance(b, dict):
            prefix = "solver.petsc." if key == "petsc_options" else TABLE_FIELDS[key]
            for sub in sorted(set(a) | set(b)):
                if a.get(sub) != b.get(sub):
                    was, is_ = (t.get(sub, "(unset)") for t in (a, b))
                    out.append(f"{prefix}{sub} {was} -> {is_}")
            continue
        name, scale, unit = FIELD_KEYS.get(key, (key.replace("_", "."), 1, ""))
        if key == "name":
            name = "name"
        shown = (_shown(a, scale, unit), _shown(b, scale, unit))
        out.append(name if shown == ("...", "...") else f"{name} {shown[0]} -> {shown[1]}")
    return out


def area_ok(frac: float, cfg: Config) -> bool:
    """Whether an area fraction meets the constraint within ``area_tol`` (relative to f)."""
    opt, f = cfg.optimization, cfg.area_fraction
    tol = opt.get("area_tol", 0.005) * f
    if opt.get("area_constraint", "equal") == "at-most":
        return frac <= f + tol
    return abs(frac - f) <= tol


@dataclass
class OptimizationResult:
    """What an optimisation returns."""

    phi: np.ndarray
    grid: levelset.Grid
    history: list[dict] = field(default_factory=list)
    converged: bool = False
    reason: str = ""
    snapshots: list[np.ndarray] = field(default_factory=list)
    # the iteration of each snapshot (levels: numbered on over the levels)
    snapshot_iterations: list[int] = field(default_factory=list)
    intuitive: dict | None = None
    rejected: int = 0  # rejected steps (failed state solve, non-finite values, no decrease)
    best_iteration: int = -1  # iteration of the best design meeting the area constraint
    best_phi: np.ndarray | None = None
    best_objective_mm: float = -np.inf
    # coarse to fine (``levels``): per level its mesh, grid, iterations, reason and wall time
    levels: list[dict] = field(default_factory=list)

    def keep_if_best(self, row: dict, phi: np.ndarray, cfg: Config) -> None:
        """Remember ``phi`` if it meets the area constraint and beats the best so far."""
        if area_ok(row["area_fraction"], cfg) and row["objective_mm"] > self.best_objective_mm:
            self.best_iteration = row["iteration"]
            self.best_phi = phi.copy()
            self.best_objective_mm = row["objective_mm"]

    def final_design(self, last: np.ndarray) -> np.ndarray:
        """The best feasible design if there is one, else ``last`` (the last accepted)."""
        return self.best_phi if self.best_phi is not None else last

    def snapshot_rows(self) -> list[int]:
        """The iteration of each snapshot."""
        return list(self.snapshot_iterations)

    @property
    def iterations(self) -> int:
        """Accepted iterations."""
        return len(self.history)


def initial_design(cfg: Config, grid: levelset.Grid) -> np.ndarray:
    """Fig. 4d: a regular array of small holes in the electrode (or of small electrode disks);
    ``initial = "intuitive"``: the intuitive design moved to the area fraction f (a start
    on the stable side, e.g. for ``stable_up_to_kV``).

    With ``hole_radius_mm = 0`` the radius is chosen so that the initial area fraction is
    f (capped below touching), which leaves the optimiser to rearrange, not to resize: on
    the square in closed form, on another membrane or one with glued bodies (whose outline
    or bodies cut the pattern) by bisection on its sharp area fraction.
    """
    opt = cfg.optimization
    if opt["initial"] == "intuitive":
        return intuitive_same_area(cfg, grid)
    nx, ny = opt["holes_x"], opt["holes_y"]
    count = nx * ny
    disks = opt["initial"] == "circles"
    x0, x1, y0, y1 = grid.extent
    cx = x0 + (np.arange(nx) + 0.5) * (x1 - x0) / nx
    cy = y0 + (np.arange(ny) + 0.5) * (y1 - y0) / ny
    centers = np.array([(x, y) for y in cy for x in cx])

    def pattern(radius: float) -> np.ndarray:
        if not disks:
            return levelset.holes(grid, nx, ny, radius)
        return levelset.circles(grid, centers, radius)

    radius = opt["hole_radius_mm"] * 1e-3
    if radius == 0.0:
        covered = cfg.area_fraction if disks else 1 - cfg.area_fraction
        cap = 0.45 * cfg.side / max(nx, ny)
        radius = min(np.sqrt(covered * cfg.side**2 / (count * np.pi)), cap)
        if grid.region is not None or cfg.bodies:  # the outline or the bodies cut it
            radius = _radius_of_fraction(cfg, grid, pattern, cap, disks)
    return pattern(radius)


def _radius_of_fraction(cfg: Config, grid: levelset.Grid, pattern, cap: float, disks: bool):
    """The radius in ``(0, cap]`` whose ``pattern`` has the sharp area fraction f (the
    cap where f cannot be reached), by bisection: the area grows with the disks' radius
    and falls with the holes'."""
    lo, hi = 0.0, cap
    if (area_fraction(cfg, grid, pattern(cap)) < cfg.area_fraction) == disks:
        return cap
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if (area_fraction(cfg, grid, pattern(mid)) < cfg.area_fraction) == disks:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _fields(level: bool) -> tuple[str, ...]:
    """The columns of ``history.csv``: ``HISTORY_FIELDS``, and ``level`` (the mesh size of
    each row's level) in a coarse-to-fine run."""
    return (*HISTORY_FIELDS, "level") if level else HISTORY_FIELDS


def history_header(level: bool = False) -> str:
    """The first line of ``history.csv`` (``level``: with the level column)."""
    return ",".join(_fields(level)) + "\n"


def history_line(row: dict) -> str:
    """One row of ``history.csv`` (the columns of ``HISTORY_FIELDS``, and ``level`` if the
    row has one)."""
    fields = _fields("level" in row)
    buf = io.StringIO()
    csv.DictWriter(buf, fieldnames=fields, lineterminator="\n").writerow(
        {k: row[k] for k in fields}
    )
    return buf.getvalue()


def history_csv(history: list[dict]) -> str:
    """The history as CSV text (the columns of ``HISTORY_FIELDS``, and ``level`` in a
    coarse-to-fine run)."""
    level = bool(history) and "level" in history[0]
    return history_header(level) + "".join(history_line(r) for r in history)


class LiveHistory:
    """``history.csv`` growing while the run runs (appended and flushed each iteration, so
    that ``tail -f`` follows it); ``run.py`` rewrites it atomically at the end."""

    def __init__(self, path: Path, history: list[dict]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # a resumed run starts the file again from the checkpoint's history
        checkpoint.write_text(self.path, history_csv(history))

    def append(self, row: dict) -> None:
        """Add one accepted iteration."""
        checkpoint.append_text(self.path, history_line(row))


def restore_records(data: dict[str, np.ndarray], result: OptimizationResult) -> None:
    """The history, snapshots, rejections and best design of a checkpoint's ``data`` into
    ``result`` (with several electrodes also the history's extra columns)."""
    extra = [str(k) for k in data.get("extra_names", [])]
    more = data.get("extra", np.zeros((len(data["history"]), 0)))
    for values, others in zip(data["history"], more, strict=True):
        row = dict(zip(HISTORY_FIELDS, values.tolist(), strict=True))
        row["iteration"] = int(row["iteration"])
        row["snes_iterations"] = int(row["snes_iterations"])
        row.update(zip(extra, others.tolist(), strict=True))
        result.history.append(row)
    result.snapshots = list(data["snapshots"])
    # a checkpoint of before the snapshots' iterations: the CLI's interval, the only one
    default = SNAPSHOT_EVERY * np.arange(len(result.snapshots))
    result.snapshot_iterations = [int(k) for k in data.get("snapshot_iterations", default)]
    result.rejected = int(data.get("rejected", 0))
    if int(data.get("best_iteration", -1)) >= 0:
        result.best_iteration = int(data["best_iteration"])
        result.best_phi = data["best_phi"]
        result.best_objective_mm = float(data["best_objective_mm"])


#: Arrays of the design's shape (``phi``'s: the grid's, stacked with several electrodes).
DESIGN_KEYS = ("phi", "best_phi", "prev_phi", "prev_g", "prev_v")
#: Arrays of the grid's shape: a state constraint's linearisation (one electrode).
CONSTRAINT_KEYS = ("constraint_gradient", "constraint_density")
#: One number per electrode.
ELECTRODE_KEYS = ("lam", "targets", "prev_lam")
#: Single numbers of a checkpoint (the loop's scalars, the ladders' counts, the records').
SCALAR_KEYS = (
    *(k for k in LOOP_KEYS if k not in ("phi", *ELECTRODE_KEYS)),
    *("rejected", "best_iteration", "best_objective_mm"),
    *("prev_J", "prev_c", "prev_xi", "scale", "constraint_slack", "dropped", "rejoin"),
)
#: Text entries; every other entry holds numbers.
TEXT_KEYS = ("reason", "config", "extra_names")
#: Written with the last accepted iterate ``prev_phi`` (``loopstate.LoopState.arrays``).
PREV_KEYS = ("prev_J", "prev_c", "prev_g", "prev_v", "prev_lam", "prev_xi", "scale", "recent")


class CheckpointDamaged(CheckpointError):
    """A checkpoint that is not complete (unreadable, missing entries, non-finite or
    inconsistent values): its previous generation may still be."""


def _shape_problem(data: dict[str, np.ndarray]) -> str | None:
    """What in ``data`` contradicts the layout of ``LoopState.arrays`` (None: nothing)."""
    design = data["phi"].shape
    electrodes = design[0] if len(design) == 3 else 1
    wanted = {k: design for k in DESIGN_KEYS}
    wanted.update({k: design[-2:] for k in CONSTRAINT_KEYS})
    wanted.update({k: () for k in SCALAR_KEYS}, **{k: (electrodes,) for k in ELECTRODE_KEYS})
    for key, shape in wanted.items():
        if key in data and data[key].shape != shape:
            return f"'{key}' has shape {data[key].shape}, expected {shape}"
    columns = {
        "history": len(HISTORY_FIELDS),
        "recent": electrodes + 1,
        "extra": len(data.get("extra_names", ())),
    }
    for key, width in columns.items():
        value = data.get(key)
        if value is None or width is None or value.size == 0:  # [] has no rows to read
            continue
        if (value.ndim, value.shape[-1:]) != (2, (width,)):
            return f"'{key}' has shape {data[key].shape}, expected (n, {width})"
    if data["snapshots"].shape[1:] != design:
        return f"'snapshots' has shape {data['snapshots'].shape}, expected (n, *{design})"
    rows = data.get("snapshot_iterations")
    if rows is not None and rows.shape != data["snapshots"].shape[:1]:
        return f"'snapshot_iterations' has shape {rows.shape}, expected ({len(data['snapshots'])},)"
    if "extra" in data and len(data["extra"]) != len(data["history"]):
        return "'extra' and 'history' have different lengths"
    return None


def _damage(data: dict[str, np.ndarray]) -> str | None:
    """Why ``data`` is not a complete checkpoint (None: it is)."""
    required = [*LOOP_KEYS, "history", "snapshots", "reason"]
    if "prev_phi" in data:
        required += PREV_KEYS
    if "constraint_gradient" in data:
        required += [*CONSTRAINT_KEYS, "constraint_slack"]
    missing = [k for k in required if k not in data]
    if missing:
        return f"incomplete, missing {missing}"
    for key, value in data.items():
        text = key in TEXT_KEYS
        kind = value.dtype.kind if value.size else ("U" if text else "f")  # [] is float
        if (kind == "U") != text or kind not in "Ubiuf":
            return f"'{key}' holds {value.dtype}, expected {'text' if text else 'numbers'}"
    problem = _shape_problem(data)
    if problem is not None:
        return problem
    # a checkpoint before the first feasible design had its best objective at -inf
    unset = () if int(data.get("best_iteration", -1)) >= 0 else ("best_objective_mm",)
    for key, value in data.items():
        if value.dtype.kind == "f" and not np.all(np.isfinite(value)) and key not in unset:
            return f"'{key}' contains NaN or Inf"
    return None


def read_checkpoint(path: Path, cfg: Config, shape: tuple[int, ...]) -> dict[str, np.ndarray]:
    """The checkpoint's arrays, checked against a run of ``cfg`` on a grid of ``shape``.

    Raises:
        CheckpointDamaged: unreadable, incomplete, non-finite or inconsistent.
        CheckpointError: a complete checkpoint of another grid or configuration.
    """
    try:
        data = checkpoint.read_npz(path)
    except (OSError, ValueError) as err:
        reason = str(err).removeprefix(f"{path}: ")
        raise CheckpointDamaged(f"{path}: {reason}") from err
    problem = _damage(data)
    if problem is not None:
        raise CheckpointDamaged(f"{path}: {problem}")
    if data["phi"].shape != shape:
        raise CheckpointError(
            f"{path}: level set of shape {data['phi'].shape} does not match the grid "
            f"{shape} of this configuration (levelset.grid = {cfg.grid_n}); "
            "resume with the configuration of the run or use another --out"
        )
    if "config" in data:
        then, now = json.loads(str(data["config"])), config_fingerprint(cfg)
        fields = sorted(k for k in set(then) | set(now) if then.get(k) != now.get(k))
        if fields:
            raise CheckpointError(
                f"{path}: written with another configuration (differences in "
                f"{', '.join(fields)}); the run's -> this one's: "
                f"{'; '.join(config_differences(then, now))}; resume with the "
                "configuration and options of the run, or start again without --resume"
            )
    return data


#: How to go on when no checkpoint generation can be resumed from.
START_AGAIN = (
    "start again without --resume (from the initial design, in this folder) or give "
    "another --out folder"
)


def _resume_data(path: Path, cfg: Config, shape: tuple[int, ...]) -> dict[str, np.ndarray] | None:
    """``resume_checkpoint`` on one process."""
    prev = checkpoint.previous(path)
    if not path.exists() and not prev.exists():
        return None
    try:
        return read_checkpoint(path, cfg, shape)
    except CheckpointDamaged as err:
        why = str(err)
    except FileNotFoundError:
        why = f"{path}: missing"
    if not prev.exists():
        raise CheckpointDamaged(f"{why}; there is no previous checkpoint {prev}: {START_AGAIN}")
    try:
        data = read_checkpoint(prev, cfg, shape)
    except CheckpointDamaged as err:
        raise CheckpointDamaged(
            f"{why}; the previous checkpoint {err}: no complete checkpoint is left: {START_AGAIN}"
        ) from None
    except FileNotFoundError:  # removed meanwhile by hand
        raise CheckpointDamaged(f"{why}; {prev}: missing: {START_AGAIN}") from None
    # both generations complete again before the run goes on (its next write keeps the
    # file it replaces as the previous one: it would keep the damaged file)
    checkpoint.restore_previous(path)
    logging.getLogger(__name__).warning(
        "%s; resuming from the previous checkpoint %s (%d iterations), copied over it",
        why,
        prev,
        len(data["history"]),
    )
    return data


def resume_checkpoint(
    path: Path, cfg: Config, shape: tuple[int, ...], comm: MPI.Comm
) -> dict[str, np.ndarray] | None:
    """The checkpoint a resume continues from: ``path``, or, when it is damaged or missing,
    its previous generation (``checkpoint.previous``; a warning names both files).

    Rank 0 reads and checks it and every rank continues from rank 0's arrays.

    Returns:
        The arrays (``read_checkpoint``), or None when neither file exists (a first run).

    Raises:
        CheckpointError: on every rank, when neither generation can be resumed from (the
            message says how to start again), or from a complete checkpoint of another grid
            or configuration.
        OSError: on every rank, when the previous generation cannot be copied over the
            damaged one (a full disk).
    """
    outcome: object = None
    if comm.rank == 0:
        try:
            outcome = _resume_data(Path(path), cfg, shape)
        except (CheckpointError, OSError) as err:  # OSError: the copy over a damaged file
            outcome = err
    outcome = comm.bcast(outcome, root=0)
    if isinstance(outcome, (CheckpointError, OSError)):
        raise outcome
    return outcome
