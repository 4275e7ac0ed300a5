"""The pictures of a run's course, from its folder: ``history.png`` (the history's columns
against iteration with a strip of patterns) and ``evolution.gif`` / ``.mp4`` (the pattern
every 5 iterations, paper videos S1-S3), for one electrode or several.

``history.csv`` and ``snapshots.npz`` are the run's (``app.designs``); with several
electrodes the snapshots are stacked ``(electrodes, ny, nx)`` per iteration, the history
has ``area_<name>``, ``multiplier_<name>`` and ``objective_<load case>_mm`` columns, and
each electrode is drawn in its own colour, as its mask is. ``history_and_animation`` reads
the folder, ``history_png`` and ``animation`` draw plain numpy data. Rank 0 only: no solve.
"""

from __future__ import annotations

import csv
import logging
import time
from pathlib import Path

import numpy as np

from dea_fenicsx import levelset
from dea_fenicsx.app import electrode_pictures
from dea_fenicsx.app.render import ELECTRODE_COLOUR, MEMBRANE_COLOUR, _figure, _targets_on
from dea_fenicsx.base import checkpoint
from dea_fenicsx.config import Config
from dea_fenicsx.optim.history import SNAPSHOT_EVERY

log = logging.getLogger(__name__)


def read_history(run_dir: Path) -> dict[str, np.ndarray] | None:
    """Columns of ``history.csv`` (None if missing or empty); while a run appends to it,
    a last line without its newline is not a row yet."""
    path = Path(run_dir) / "history.csv"
    if not path.is_file():
        return None
    with open(path, newline="") as f:
        lines = f.readlines()
    if lines and not lines[-1].endswith("\n"):
        lines.pop()
    rows = list(csv.DictReader(lines))
    if not rows:
        return None
    try:
        return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}
    except (TypeError, ValueError) as err:
        # only the pictures of the history read it: they are left out, the rest goes on
        log.warning("%s is damaged (%s): no history picture", path, err)
        return None


def read_snapshots(
    run_dir: Path, grid: levelset.Grid, final: np.ndarray, history: dict | None
) -> list[tuple[int, np.ndarray]]:
    """``(iteration, phi)`` of ``snapshots.npz`` (at its ``iteration`` array; a folder
    without one: every ``SNAPSHOT_EVERY`` iterations from 0) plus the final design at the
    last iteration; ``phi`` of the shape of ``final`` (one level set on ``grid``, or
    several stacked)."""
    path = Path(run_dir) / "snapshots.npz"
    out: list[tuple[int, np.ndarray]] = []
    if path.is_file():
        try:
            data = checkpoint.read_npz(path)
        except checkpoint.ReadError as err:
            # the animation's frames only: it shows the final design alone
            log.warning("%s; the animation shows the final design only", err)
            data = {}
        phis = data.get("phi", np.zeros((0,)))
        its = data.get("iteration", SNAPSHOT_EVERY * np.arange(len(phis)))
        shapes = final.shape[-2:] == grid.shape and phis.shape[1:] == final.shape
        if shapes and len(its) == len(phis):
            out = [(int(k), p) for k, p in zip(its, phis, strict=True)]
    last = int(history["iteration"][-1]) if history is not None else (out[-1][0] if out else 0)
    if not out or out[-1][0] != last or not np.array_equal(out[-1][1], final):
        out.append((last, final))
    return out


def history_and_animation(
    cfg: Config, design: tuple, run_dir: Path, out: Path, parts: tuple, log_to: tuple
) -> None:
    """``history.png`` and ``evolution.gif``/``.mp4`` (rank 0) of the ``parts`` asked for;
    ``design``: the grid and the run's final design (one level set, or several stacked);
    ``log_to``: the files written and the times, filled in."""
    files, times = log_to
    grid, phi = design
    history = read_history(run_dir)
    snaps = read_snapshots(run_dir, grid, phi, history)
    if "history" in parts:
        t0 = time.perf_counter()
        if history is None:
            log.warning("no history.csv in %s: no history.png", run_dir)
        else:
            _history_png(cfg, history, snaps, grid, out / "history.png")
            files["history"] = ["history.png"]
        times["history.png"] = time.perf_counter() - t0
    if "animation" in parts:
        t0 = time.perf_counter()
        objective = {}
        if history is not None:
            its = history["iteration"].astype(int)
            objective = dict(zip(its, history["objective_mm"], strict=True))
        frames = []
        for k, p in snaps:
            label = f"{cfg.name}  iteration {k}"
            if k in objective:
                label += f"  J = {objective[k]:.3f} mm"
            frames.append((label, p))
        points = np.array([t.point for t in cfg.targets]) * 1e3
        directions = np.array([t.direction for t in cfg.targets])
        written = animation(
            frames,
            grid,
            cfg.half * 1e3,
            out / "evolution.gif",
            out / "evolution.mp4",
            targets=(points, directions),
        )
        files["animation"] = [p.name for p in written]
        times["evolution"] = time.perf_counter() - t0


def _history_png(cfg: Config, history: dict, snaps: list, grid: levelset.Grid, path: Path) -> None:
    """``history.png``: with several electrodes each one's area, target and multiplier, and
    each load case's objective beside the total (those of its columns the history has)."""
    electrodes = {e.name: e.area_fraction for e in cfg.electrodes} or None
    cases = tuple(c.name for c in cfg.load_cases if f"objective_{c.name}_mm" in history)
    history_png(
        history,
        snaps,
        grid,
        cfg.half * 1e3,
        path,
        area_target=None if electrodes else cfg.area_fraction,
        title=f"{cfg.name}: optimisation history",
        electrodes=electrodes,
        load_cases=cases if electrodes else (),
    )


def _coloured(phi: np.ndarray) -> list[tuple[np.ndarray, str]]:
    """The level sets of a design with their colours: one electrode gold, several
    (stacked ``(n, ny, nx)``) each in its own, as their masks are drawn."""
    if np.ndim(phi) == 2:
        return [(phi, ELECTRODE_COLOUR)]
    return [(p, electrode_pictures.colour(i)) for i, p in enumerate(phi)]


def _pattern_ax(ax, grid, phi, half_mm: float, label: str = "") -> None:
    """A small picture of ``{phi > 0}`` (reference configuration, mm); on a grid with a
    membrane ``region``, the electrode cut to it on the membrane's own outline and holes
    (the grid's extent shown). Several electrodes (``phi`` stacked): one colour each."""
    X, Y = grid.X * 1e3, grid.Y * 1e3
    # held off keep-out zones and bodies on the square too
    phi = np.stack([grid.confine(p) for p in phi]) if np.ndim(phi) == 3 else grid.confine(phi)
    if grid.region is None:
        ax.set_facecolor(MEMBRANE_COLOUR)
        ax.set_xlim(-half_mm, half_mm)
        ax.set_ylim(-half_mm, half_mm)
    else:
        top = max(float(grid.region.max()), 1e-12) * 2
        ax.contourf(X, Y, grid.region, levels=[0.0, top], colors=[MEMBRANE_COLOUR])
        ax.contour(X, Y, grid.region, levels=[0.0], colors="0.3", linewidths=0.8)
        ax.set_xlim(X[0, 0], X[0, -1])
        ax.set_ylim(Y[0, 0], Y[-1, 0])
    for p, colour in _coloured(phi):
        if np.any(p > 0):
            top = max(float(p.max()), 1e-12) * 2
            ax.contourf(X, Y, p, levels=[0.0, top], colors=[colour])
            ax.contour(X, Y, p, levels=[0.0], colors="k", linewidths=0.5)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    if label:
        ax.set_title(label, fontsize=8)


def history_png(
    history: dict[str, np.ndarray],
    snapshots: list[tuple[int, np.ndarray]],
    grid,
    half_mm: float,
    path: Path,
    area_target: float | None = None,
    title: str = "",
    electrodes: dict[str, float] | None = None,
    load_cases: tuple[str, ...] = (),
) -> Path:
    """Objective, area fraction and Lagrange multiplier against iteration, with a strip of
    the pattern at a few iterations (paper Fig. 4-7 d). Rank 0.

    Args:
        history: Columns of ``history.csv`` (``iteration``, ``objective_mm``,
            ``area_fraction``, ``lagrange_multiplier``; ``smoothing_mm``, if there, marks
            where the smoothing changes).
        snapshots: ``(iteration, phi)`` pairs to show in the strip (at most 6 are used).
        electrodes: Several electrodes: name -> area fraction target; each one's
            ``area_<name>`` column is drawn in its colour with its target and its
            ``multiplier_<name>`` (a folder without them: ``lagrange_multiplier``, the first
            electrode's), and the snapshots are stacked.
        load_cases: The load cases whose ``objective_<name>_mm`` columns are drawn beside
            the total.
    """
    it = history["iteration"]
    # where the smoothing changes: the refinement phase (``smoothing_continuation``); its J
    # is that of a sharper electrode, a step up by construction
    eps = history.get("smoothing_mm")
    changes = [] if eps is None else np.flatnonzero(np.diff(eps) != 0) + 1
    nstrip = min(len(snapshots), 6)
    pick = np.unique(np.linspace(0, len(snapshots) - 1, nstrip).round().astype(int))
    shown = [snapshots[i] for i in pick] if nstrip else []
    fig = _figure(9.0, 7.2 if nstrip else 6.0)
    nrows = 4 if nstrip else 3
    gs = fig.add_gridspec(nrows, max(nstrip, 1), height_ratios=[1, 1, 1, 1.05][:nrows])
    multiplier, each = _multipliers(history, electrodes)
    rows = [
        ("objective_mm", "objective J (mm)", "C0"),
        ("area_fraction", "area fraction", "C1"),
        ("lagrange_multiplier", multiplier, "C2"),
    ]
    first = None
    for r, (key, label, colour) in enumerate(rows):
        ax = fig.add_subplot(gs[r, :], sharex=first)
        first = first or ax
        if r == 2:
            _iteration_axis(ax)
        if key == "area_fraction" and electrodes:
            _electrode_columns(ax, history, electrodes, "area")
        elif key == "lagrange_multiplier" and each:
            _electrode_columns(ax, history, electrodes, "multiplier")
        else:
            ax.plot(it, history[key], color=colour, lw=1.5, label="total" if r == 0 else None)
        if key == "objective_mm" and load_cases:
            for k, case in enumerate(load_cases):
                column = history[f"objective_{case}_mm"]
                ax.plot(it, column, color=f"C{4 + k}", lw=1.0, ls="--", label=case)
            ax.legend(fontsize=8, loc="best")
        _mark_smoothing(ax, it, eps, changes, annotate=r == 0)
        if key == "area_fraction" and area_target is not None:
            ax.axhline(area_target, color="k", ls="--", lw=0.8, label=f"target {area_target:g}")
            ax.legend(fontsize=8, loc="best")
        ax.set_ylabel(label, fontsize=9)
        ax.grid(alpha=0.3)
        if r < 2:
            ax.tick_params(labelbottom=False)
        for k, _ in shown:
            ax.axvline(k, color="0.6", lw=0.6, ls=":")
    if nstrip:
        for c, (k, phi) in enumerate(shown):
            ax = fig.add_subplot(gs[3, c])
            _pattern_ax(ax, grid, phi, half_mm, f"iteration {k}")
    if title:
        fig.suptitle(title, fontsize=12)
    path = Path(path)
    fig.savefig(path)
    return path


def _iteration_axis(ax) -> None:
    """The shared iteration axis: labelled, ticked at whole iterations (a short run's
    automatic ticks fall at quarter iterations)."""
    from matplotlib.ticker import MaxNLocator

    ax.set_xlabel("iteration")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))


def _multipliers(history: dict, electrodes: dict[str, float] | None) -> tuple[str, bool]:
    """The multiplier axis's label, and whether each electrode's ``multiplier_<name>``
    is drawn (a folder of before those columns: ``lagrange_multiplier``, the first's)."""
    each = bool(electrodes) and all(f"multiplier_{n}" in history for n in electrodes)
    if electrodes and not each:
        return f"Lagrange multiplier ({next(iter(electrodes))})", False
    return "Lagrange multiplier", each


def _mark_smoothing(ax, it: np.ndarray, eps, changes, annotate: bool) -> None:
    """A red dashed line at each iteration ``changes`` where the smoothing ``eps`` changes,
    with its new value (``annotate``)."""
    for i in changes:
        ax.axvline(it[i], color="C3", lw=0.9, ls="--")
        if annotate:
            ax.annotate(
                f"smoothing {eps[i]:g} mm",
                (it[i], 0.04),
                xycoords=("data", "axes fraction"),
                xytext=(-3, 0),
                textcoords="offset points",
                ha="right",
                fontsize=8,
                color="C3",
            )


def _electrode_columns(
    ax, history: dict[str, np.ndarray], electrodes: dict[str, float], column: str
) -> None:
    """Each electrode's ``<column>_<name>`` against iteration in its colour; an area's
    target dashed."""
    for i, (name, target) in enumerate(electrodes.items()):
        colour = electrode_pictures.colour(i)
        values = history[f"{column}_{name}"]
        ax.plot(history["iteration"], values, color=colour, lw=1.5, label=name)
        if column == "area":
            ax.axhline(target, color=colour, ls="--", lw=0.8)
    ax.legend(fontsize=8, loc="best")


def _frame(grid, phi, half_mm: float, label: str, size: int, targets=None) -> np.ndarray:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(size / 100, size / 100), dpi=100)
    ax = fig.add_axes([0.02, 0.02, 0.96, 0.88])
    _pattern_ax(ax, grid, phi, half_mm)
    if targets is not None:
        _targets_on(ax, targets[0], targets[1], 0.2 * half_mm)
    fig.text(0.5, 0.95, label, ha="center", va="center", fontsize=10)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def animation(
    frames: list[tuple[str, np.ndarray]],
    grid,
    half_mm: float,
    gif: Path,
    mp4: Path | None = None,
    fps: float = 8.0,
    size: int = 400,
    max_frames: int = 150,
    targets: tuple[np.ndarray, np.ndarray] | None = None,
) -> list[Path]:
    """Evolution animation of the pattern (paper videos S1-S3): a GIF, and an MP4 when
    imageio has a video writer (imageio-ffmpeg or PyAV); rank 0.

    Args:
        frames: ``(label, phi)`` per frame; subsampled to at most ``max_frames``, keeping
            the first and last.
        size: Frame width and height in pixels (a multiple of 16 suits video codecs).
        targets: ``(points (M, 2) mm, directions (M, 2))`` to mark on every frame.

    Returns:
        The files written.
    """
    import imageio.v3 as iio

    if len(frames) > max_frames:
        keep = np.unique(np.linspace(0, len(frames) - 1, max_frames).round().astype(int))
        frames = [frames[i] for i in keep]
    images = np.stack([_frame(grid, phi, half_mm, lab, size, targets) for lab, phi in frames])
    # hold the final design for a second
    hold = max(1, int(fps))
    images = np.concatenate([images, np.repeat(images[-1:], hold, axis=0)])
    gif = Path(gif)
    iio.imwrite(gif, images, extension=".gif", duration=int(1000 / fps), loop=0)
    written = [gif]
    if mp4 is not None:
        import importlib.util

        plugin = next((p for p in ("imageio_ffmpeg", "av") if importlib.util.find_spec(p)), None)
        if plugin is None:
            log.info("%s skipped: no video writer (pip install imageio-ffmpeg)", Path(mp4).name)
            return written
        try:
            kwargs = {"plugin": "pyav", "codec": "libx264"} if plugin == "av" else {}
            iio.imwrite(Path(mp4), images, extension=".mp4", fps=fps, **kwargs)
            written.append(Path(mp4))
        except Exception as err:  # noqa: BLE001 - a broken video backend must not stop a run
            Path(mp4).unlink(missing_ok=True)
            log.warning("%s skipped: %s", Path(mp4).name, err)
    return written
