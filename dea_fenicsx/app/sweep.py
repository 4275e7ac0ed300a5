"""Parameter sweeps: ``dea-fenicsx sweep voltage RUN_DIR`` (paper Fig. 10) and
``dea-fenicsx sweep area CASE`` (paper Fig. 5).

The voltage sweep solves the optimised design of a run folder and its intuitive
counterpart from 0 to ``--to`` kV, each voltage warm-started from the previous one. When
the membrane loses stability (SNES fails even after step halving) the sweep of that design
stops at the last converged voltage, which is recorded and reported. The improvement is
``alpha(V) = (J_opt - J_int) / J_int`` (eq. 22) wherever both designs converged. At each
converged voltage the smallest tangent eigenvalue is recorded, and each design's branch is
continued to its end (``stability.critical_voltage``: its critical voltage to 0.01 kV,
whether it is a limit point).
"""

from __future__ import annotations

import csv
import io
import logging
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mpi4py import MPI

from dea_fenicsx.app import interrupt, memory, runlock
from dea_fenicsx.app.designs import percent_text
from dea_fenicsx.base import checkpoint
from dea_fenicsx.config import Config, ConfigError, max_voltage_kV, petsc_files
from dea_fenicsx.state import SolverDivergedError, stability

log = logging.getLogger(__name__)

VOLTAGE_CSV = "sweep_voltage.csv"
VOLTAGE_PNG = "sweep_voltage.png"
VOLTAGE_JSON = "sweep_voltage.json"


@dataclass
class DesignSweep:
    """Objective (mm) of one design against voltage (kV)."""

    name: str
    voltages_kV: list[float] = field(default_factory=list)
    objective_mm: list[float] = field(default_factory=list)
    snes_iterations: list[int] = field(default_factory=list)
    stopped: str = ""  # why the sweep stopped early ("" when it reached the end)
    last_converged_kV: float = 0.0
    min_eigenvalue: list[float] = field(default_factory=list)  # N/m^3, ``stability``
    critical: dict | None = None  # ``stability.Critical.record()`` of the design's branch


def sweep_design(
    problem, phi: np.ndarray, name: str, voltages: np.ndarray, step=None, spectrum=None
) -> DesignSweep:
    """Solve one design at increasing ``voltages`` (V), warm-starting each from the last.

    ``step(name, volts, objective_mm)`` is called after each converged voltage (progress);
    ``spectrum``: a ``stability.TangentSpectrum`` of the state, whose smallest eigenvalue is
    recorded at each converged voltage (None: not). Collective.
    """
    out = DesignSweep(name)

    def eigenvalue() -> None:
        if spectrum is not None:
            out.min_eigenvalue.append(spectrum.smallest())

    first = True
    for v in voltages:
        if interrupt.requested(problem.state.comm):
            out.stopped = f"{name} design: interrupted before {v / 1e3:.4g} kV"
            break
        if v == 0.0:
            j, its = 0.0, 0
            problem.set_levelset(phi)
            if spectrum is not None:
                problem.state.solve(0.0, warm=False)  # the prestretched state, for its tangent
        else:
            try:
                info = problem.solve(phi, voltage=float(v), warm=not first)
            except SolverDivergedError as err:
                reached = err.voltage_reached
                if reached > (out.voltages_kV[-1] * 1e3 if out.voltages_kV else 0.0) + 1e-9:
                    out.voltages_kV.append(reached / 1e3)
                    out.objective_mm.append(-problem.state.objective() * 1e3)
                    out.snes_iterations.append(int(err.iterations))
                    eigenvalue()
                out.stopped = (
                    f"{name} design: no equilibrium at {err.voltage_tried / 1e3:.4g} kV "
                    f"({err.reason}); last converged voltage {reached / 1e3:.4g} kV"
                )
                break
            first = False
            j, its = -problem.state.objective() * 1e3, int(info.snes_iterations)
        out.voltages_kV.append(float(v) / 1e3)
        out.objective_mm.append(j)
        out.snes_iterations.append(its)
        eigenvalue()
        if step is not None:
            step(name, float(v), j)
    out.last_converged_kV = out.voltages_kV[-1] if out.voltages_kV else 0.0
    return out


ROW_KEYS = [
    "voltage_kV",
    "optimized_mm",
    "intuitive_mm",
    "alpha_percent",
    "optimized_min_eigenvalue",
    "intuitive_min_eigenvalue",
]


def improvement(opt: DesignSweep, ref: DesignSweep) -> list[dict]:
    """Rows over the union of voltages: objective of each design (None where it did not
    converge), ``alpha_percent = 100 (J_opt - J_int) / |J_int|`` where both exist, and each
    design's smallest tangent eigenvalue (N/m^3; None where not recorded)."""
    a = dict(zip(np.round(opt.voltages_kV, 9), opt.objective_mm, strict=True))
    b = dict(zip(np.round(ref.voltages_kV, 9), ref.objective_mm, strict=True))
    mu_a = dict(zip(np.round(opt.voltages_kV, 9), opt.min_eigenvalue, strict=False))
    mu_b = dict(zip(np.round(ref.voltages_kV, 9), ref.min_eigenvalue, strict=False))
    rows = []
    for v in sorted(set(a) | set(b)):
        jo, ji = a.get(v), b.get(v)
        alpha = None
        if jo is not None and ji is not None and abs(ji) > 1e-12:
            alpha = 100.0 * (jo - ji) / abs(ji)
        values = (float(v), jo, ji, alpha, mu_a.get(v), mu_b.get(v))
        rows.append(dict(zip(ROW_KEYS, values, strict=True)))
    return rows


def rows_csv(rows: list[dict]) -> str:
    """CSV text of ``improvement`` rows (empty cells where a value is missing)."""
    buf = io.StringIO()
    keys = ROW_KEYS
    w = csv.DictWriter(buf, fieldnames=keys, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: "" if r[k] is None else f"{r[k]:.10g}" for k in keys})
    return buf.getvalue()


def voltage_png(
    rows: list[dict],
    path: Path,
    title: str = "",
    stopped: dict[str, float] | None = None,
    critical: dict[str, dict] | None = None,
) -> Path:
    """Directional displacement of both designs and alpha(V) against voltage (Fig. 10),
    and the smallest tangent eigenvalue relative to its 0 kV value.

    ``stopped``: design name -> last converged voltage (kV) of the designs that lost
    stability; marked with x and named in the legend. ``critical``: design name -> its
    ``stability.Critical.record()``: a vertical line at each critical voltage, the
    eigenvalues of the sweep and of the continuation in the third panel.
    """
    stopped = stopped or {}
    critical = critical or {}
    from matplotlib.figure import Figure

    fig = Figure(figsize=(15, 4.4), dpi=100, layout="constrained")
    ax1, ax2, ax3 = fig.subplots(1, 3)
    colours = {"optimized": "C0", "intuitive": "C1"}
    for name, c in critical.items():
        kind = "limit point" if c["limit_point"] else "solver failure"
        label = f"{name}: critical {c['critical_voltage_kV']:.2f} kV ({kind})"
        for ax in (ax1, ax2, ax3):
            ax.axvline(c["critical_voltage_kV"], color=colours.get(name, "k"), ls=":", lw=1.2)
        # the sweep's voltages and the continuation's (dense near the end of the branch)
        key = f"{name}_min_eigenvalue"
        pts = [(r["voltage_kV"], r[key]) for r in rows if r.get(key) is not None]
        v, mu = np.array(sorted({*pts, *zip(c["path_kV"], c["path_eigenvalue"], strict=True)})).T
        ax3.plot(
            v, mu / c["min_eigenvalue_0kV"], "o-", ms=3, color=colours.get(name, "k"), label=label
        )
    ax3.axhline(0.0, color="k", lw=0.6)
    ax3.set_xlabel("voltage (kV)")
    ax3.set_ylabel("smallest tangent eigenvalue / its 0 kV value")
    ax3.grid(alpha=0.3)
    if critical:
        ax3.legend(fontsize=8)
    for key, label, style in (
        ("optimized_mm", "optimized", "o-"),
        ("intuitive_mm", "intuitive", "s--"),
    ):
        pts = [(r["voltage_kV"], r[key]) for r in rows if r[key] is not None]
        if pts:
            v, j = np.array(pts).T
            if label in stopped:
                label += f" (no equilibrium beyond {stopped[label]:.3g} kV: x)"
                ax1.plot(v[-1:], j[-1:], "x", color="k", ms=9)
            ax1.plot(v, j, style, ms=4, label=label)
    ax1.set_xlabel("voltage (kV)")
    ax1.set_ylabel("directional displacement J (mm)")
    ax1.grid(alpha=0.3)
    ax1.legend()
    pts = [(r["voltage_kV"], r["alpha_percent"]) for r in rows if r["alpha_percent"] is not None]
    if pts:
        v, a = np.array(pts).T
        ax2.plot(v, a, "o-", color="C2", ms=4)
    ax2.axhline(0.0, color="k", lw=0.6)
    ax2.set_xlabel("voltage (kV)")
    ax2.set_ylabel("improvement alpha (%)")
    ax2.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=12)
    path = Path(path)
    fig.savefig(path)
    return path


def sweep_voltage(
    run_dir: Path,
    to_kV: float = 8.0,
    steps: int = 16,
    config: str | None = None,
    out: Path | None = None,
    quiet: bool = False,
    comm: MPI.Comm = MPI.COMM_WORLD,
    petsc: list[str] | None = None,
    force: bool = False,
    solver: list[str] | None = None,
) -> dict:
    """Voltage sweep of a run folder's optimised design and its intuitive counterpart.

    Writes ``sweep_voltage.csv``, ``sweep_voltage.png`` and ``sweep_voltage.json`` to
    ``out`` (default ``run_dir``); rank 0 writes, the solves are collective. ``petsc``:
    ``KEY=VALUE`` PETSc options over the configuration's, ``solver`` its strategies
    (``app.options.with_petsc``); ``force``: build the problem even if its memory estimate does
    not fit (``memory``).

    Returns:
        The JSON summary: ``rows`` (``ROW_KEYS``), per design the ``last_converged_kV``,
        ``stopped`` message and ``critical`` record (``stability.Critical``).
    """
    from dea_fenicsx.app.options import with_petsc
    from dea_fenicsx.app.report import on_grid, read_config, read_design
    from dea_fenicsx.optim.analysis import Problem

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"{run_dir}: no such run folder")
    if not 0 < to_kV <= max_voltage_kV():
        raise ConfigError(f"--to {to_kV}: must lie in (0, {max_voltage_kV():g}] kV")
    if steps < 1:
        raise ConfigError(f"--steps {steps}: must be at least 1")
    out = Path(out) if out is not None else run_dir
    cfg = with_petsc(petsc_files.placed(read_config(run_dir, config), out), petsc, solver)
    memory.check(cfg, "solve", force, comm)
    grid, phi = read_design(run_dir, cfg)
    problem = Problem.build(cfg, comm)
    phi = on_grid(grid, phi, problem.grid)
    voltages = np.linspace(0.0, to_kV * 1e3, steps + 1)
    bar = None
    if not quiet:
        from dea_fenicsx.base import logs

        bar = logs.progress(2 * steps, "sweep voltage", unit="V", comm=comm)

    def step(name: str, volts: float, j: float) -> None:
        log.debug("sweep %s: %.4g kV -> %.5f mm", name, volts / 1e3, j)
        if bar is not None and volts > 0:
            bar.update(1)
            bar.set_postfix(design=name, V=f"{volts / 1e3:.2f} kV", J=f"{j:.3f} mm")

    spectrum = stability.TangentSpectrum(problem.state)

    def design(levels: np.ndarray, name: str) -> DesignSweep:
        s = sweep_design(problem, levels, name, voltages, step, spectrum)
        if not interrupt.requested(comm):
            # the branch continued from 0 kV in the sweep's step to its end: a cold solve at
            # the sweep's last voltage may land on another equilibrium past the loss of
            # tension (the sweep's own warm steps may have crossed to one too)
            s.critical = stability.critical_voltage(
                problem.state, 0.0, voltages[1], spectrum=spectrum
            ).record()
        return s

    with interrupt.catch():
        sweeps = [design(phi, "optimized")]
        sweeps.append(design(problem.intuitive(), "intuitive"))
        signum = interrupt.requested(comm)
    if bar is not None:
        bar.close()
    rows = improvement(*sweeps)
    for s in sweeps:
        if s.stopped:
            log.warning("%s", s.stopped)
    return _write_voltage_sweep(cfg, out, rows, sweeps, (to_kV, steps), signum, comm)


def _write_voltage_sweep(
    cfg: Config,
    out: Path,
    rows: list[dict],
    sweeps: list[DesignSweep],
    asked: tuple[float, int],
    signum: int,
    comm: MPI.Comm,
) -> dict:
    """The summary of a voltage sweep, its files (rank 0) and, after a signal, the error
    that says what was written; ``asked``: the last voltage (kV) and the steps."""
    to_kV, steps = asked
    stopped = {s.name: s.last_converged_kV for s in sweeps if s.stopped}
    relaxed = bool(cfg.branches)  # its equilibria: a design for a time's objective is not
    summary = {
        "case": cfg.name,
        "response": "equilibrium (branches relaxed)" if relaxed else "equilibrium",
        "to_kV": to_kV,
        "steps": steps,
        "rows": rows,
        "designs": {
            s.name: {
                "last_converged_kV": s.last_converged_kV,
                "stopped": s.stopped,
                "critical": s.critical,
            }
            for s in sweeps
        },
    }
    if signum:
        summary["reason"] = "interrupted"
    if comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        checkpoint.write_text(out / VOLTAGE_CSV, rows_csv(rows))
        checkpoint.write_json(out / VOLTAGE_JSON, summary)
        critical = {s.name: s.critical for s in sweeps if s.critical is not None}
        title = f"{cfg.name}: voltage sweep" + (", equilibria (branches relaxed)" * relaxed)
        voltage_png(rows, out / VOLTAGE_PNG, title, stopped, critical)
        log.info("wrote to %s/: %s %s %s", out, VOLTAGE_CSV, VOLTAGE_PNG, VOLTAGE_JSON)
    if signum:
        # a sweep has no checkpoint: its solves are cheap next to an optimisation
        raise interrupt.Interrupted(
            signum,
            f"interrupted by {signal.Signals(signum).name}; the voltages done are in "
            f"{out / VOLTAGE_CSV} and {VOLTAGE_JSON}; run the command again for the whole sweep",
        )
    return summary


def cmd_sweep_voltage(args) -> int:
    """``sweep voltage``: the Fig. 10 sweep of a run folder."""
    from dea_fenicsx.base import logs

    comm = MPI.COMM_WORLD
    run_dir = Path(args.run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"{run_dir}: no such run folder")
    # RUN_DIR is only read when --out is elsewhere: then it is not locked
    with runlock.hold(args.out or run_dir, comm):
        logs.log_to(args.out or run_dir, comm)
        summary = sweep_voltage(
            run_dir,
            to_kV=args.to,
            steps=args.steps,
            config=args.config,
            out=args.out,
            quiet=args.quiet,
            comm=comm,
            petsc=args.petsc,
            force=args.force,
            solver=args.solver,
        )
    if comm.rank == 0 and not args.quiet:
        print(f"{'kV':>7} {'optimized mm':>13} {'intuitive mm':>13} {'alpha %':>9}")
        for r in summary["rows"]:
            cells = [
                f"{r['voltage_kV']:7.3f}",
                *(
                    f"{r[k]:13.4f}" if r[k] is not None else f"{'-':>13}"
                    for k in ("optimized_mm", "intuitive_mm")
                ),
                f"{r['alpha_percent']:+9.2f}" if r["alpha_percent"] is not None else f"{'-':>9}",
            ]
            print(" ".join(cells))
        for name, d in summary["designs"].items():
            # an early stop was logged as a warning (stderr, run.log)
            if not d["stopped"]:
                print(f"{name}: converged up to {d['last_converged_kV']:g} kV")
            if d["critical"] is not None:
                print(f"{name}: {stability.describe(d['critical'])}")
        if summary["response"] != "equilibrium":
            print(f"the sweep's states: {summary['response']}, not a march through time")
        print(f"files in {args.out or run_dir}/: {VOLTAGE_CSV} {VOLTAGE_PNG} {VOLTAGE_JSON}")
    return 0


# -- area sweep (paper Fig. 5) ------------------------------------------------------------


AREA_CSV = "area_fraction.csv"
AREA_PNG = "area_fraction.png"
AREA_YLABEL = "objective: sum of directional displacements (mm)"
AREA_FIELDS = (
    "area_fraction_target",
    "area_fraction",
    "displacement_mm",
    "intuitive_mm",
    "intuitive_sharp_mm",
    "improvement_percent",
    "improvement_smoothed_percent",
    "conforming_mm",
    "iterations",
    "reason",
    "wall_s",
)


def area_row(f: float, res: dict, wall_s: float) -> dict:
    """One row of the area table (``AREA_FIELDS``) from a run's ``result.json`` content."""
    return {
        "area_fraction_target": f,
        "area_fraction": res["area_fraction"],
        "displacement_mm": res["objective_mm"],
        "intuitive_mm": res["intuitive"]["objective_mm"],
        "intuitive_sharp_mm": res["intuitive"].get("objective_sharp_mm") or "",
        # sharp against sharp when the designs were solved on conforming meshes
        "improvement_percent": res["improvement_percent"],
        "improvement_smoothed_percent": res.get("improvement_smoothed_percent"),
        "conforming_mm": res.get("conforming", {}).get("objective_mm", ""),
        "iterations": res["iterations"],
        "reason": res["reason"],
        "wall_s": wall_s,
    }


def sweep_area(
    cfg,
    fractions: list[float],
    out: Path,
    max_iter: int | None = None,
    quiet: bool = True,
    verify: bool = True,
    pictures: bool = True,
    comm: MPI.Comm = MPI.COMM_WORLD,
    resume: bool = False,
) -> list[dict]:
    """One optimisation per area fraction: the table and plot of the paper's Fig. 5.

    Each fraction's run folder is ``out/f0.45`` etc. (the files of ``optimize``); the
    table goes to ``out/area_fraction.csv``, the plot to ``out/area_fraction.png``.
    ``resume`` continues each run from its checkpoint. On SIGINT or SIGTERM the running
    optimisation saves itself (``run.optimize_case``), the table of the fractions done is
    written and ``interrupt.Interrupted`` says how to resume.

    Returns:
        One row per fraction with the fields of ``AREA_FIELDS``.
    """
    from dea_fenicsx.app.run import optimize_case
    from dea_fenicsx.config import replace

    out = Path(out)
    rows: list[dict] = []
    with interrupt.catch():
        for f in sorted(set(fractions)):
            t0 = time.perf_counter()
            try:
                res = optimize_case(
                    replace(cfg, area_fraction=f),
                    out / f"f{f:.2f}",
                    resume=resume,
                    max_iter=max_iter,
                    quiet=True,
                    comm=comm,
                    verify=verify,
                    pictures=pictures,
                )
            except interrupt.Interrupted as err:
                _area_table(rows, out, cfg, comm)
                command = interrupt.resume_command(
                    ["dea-fenicsx", "sweep", "area", cfg.name, "--out", str(out)], comm
                )
                raise interrupt.Interrupted(
                    err.signum,
                    f"interrupted by {signal.Signals(err.signum).name} at f = {f:.2f} "
                    f"({len(rows)} fractions done, in {out / AREA_CSV}; the run of f = "
                    f"{f:.2f} is saved in {out / f'f{f:.2f}'}); continue with: {command}",
                ) from None
            rows.append(area_row(f, res, time.perf_counter() - t0))
            if not quiet and comm.rank == 0:
                r = rows[-1]
                print(
                    f"f = {f:.2f}: {r['displacement_mm']:.4f} mm (area fraction "
                    f"{r['area_fraction']:.4f}, {percent_text(r['improvement_percent'])} vs "
                    f"intuitive), {r['iterations']} iterations ({r['reason']}), "
                    f"{r['wall_s']:.0f} s",
                    flush=True,
                )
    _area_table(rows, out, cfg, comm)
    return rows


def _area_table(rows: list[dict], out: Path, cfg, comm: MPI.Comm) -> None:
    """``area_fraction.csv`` and ``.png`` of the rows (rank 0; nothing without rows)."""
    if comm.rank == 0 and rows:
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=AREA_FIELDS, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        checkpoint.write_text(out / AREA_CSV, buf.getvalue())
        title, ylabel = f"{cfg.name}, {cfg.voltage / 1e3:g} kV", AREA_YLABEL
        if cfg.time is not None:  # the march's objective, not the equilibrium's at the voltage
            from dea_fenicsx.app.timeresponse import time_labels

            title, ylabel = time_labels(cfg)
        area_png(rows, out / AREA_PNG, title, ylabel)


def area_png(rows: list[dict], path: Path, title: str, ylabel: str = AREA_YLABEL) -> Path:
    """Displacement against area fraction (optimised, conforming check, intuitive)."""
    import matplotlib.pyplot as plt

    fig = area_figure(rows, title, ylabel)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def area_figure(rows: list[dict], title: str, ylabel: str = AREA_YLABEL):
    """The figure of ``area_png`` (a matplotlib ``Figure``, drawn, not saved)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fs = [r["area_fraction_target"] for r in rows]
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ax.plot(fs, [r["displacement_mm"] for r in rows], "o-", label="optimised")
    conf = [(f, r["conforming_mm"]) for f, r in zip(fs, rows, strict=True)]
    conf = [c for c in conf if c[1] != ""]
    if conf:
        ax.plot(*zip(*conf, strict=True), "x", ms=8, label="optimised, conforming mesh")
    j_int = rows[0]["intuitive_mm"]
    ax.axhline(j_int, color="k", ls="--", lw=1, label=f"intuitive ({j_int:.2f} mm)")
    ax.set_xlabel("area fraction f")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    # where the points leave room: fixed in the lower right it hid the conforming mark of
    # the largest fraction, which lies below the optimised curve
    ax.legend(loc="best")
    fig.tight_layout()
    fig.canvas.draw()
    return fig


def parse_fractions(text: str) -> list[float]:
    """``"0.2:0.5:0.05"`` (inclusive of the end) or ``"0.2,0.3,0.45"`` -> fractions."""
    try:
        if ":" in text:
            start, stop, inc = (float(t) for t in text.split(":"))
            if inc <= 0:
                raise ValueError
            values = list(np.arange(start, stop + 0.5 * inc, inc))
        else:
            values = [float(t) for t in text.split(",") if t.strip()]
    except ValueError as err:
        raise ConfigError(
            f"--fractions {text!r}: give start:stop:step or a comma list, e.g. 0.2:0.5:0.05"
        ) from err
    if not values or not all(0 < f < 1 for f in values):
        raise ConfigError(f"--fractions {text!r}: every fraction must lie in (0, 1)")
    return [round(float(f), 12) for f in values]


def cmd_sweep_area(args) -> int:
    """``sweep area``: one optimisation per area fraction (Fig. 5)."""
    from dea_fenicsx import config
    from dea_fenicsx.app.options import with_petsc

    fractions = parse_fractions(args.fractions)
    cfg = config.load(args.case)
    if cfg.electrodes:
        # optimization.area_fraction is not theirs: every run would be the same one
        names = ", ".join(e.name for e in cfg.electrodes)
        raise ConfigError(
            f"sweep area: {cfg.name} has several electrodes ({names}), each with its own "
            "electrodes[i].area_fraction; optimize a config per set of fractions instead"
        )
    if args.mesh is not None:
        cfg = config.replace(cfg, mesh_n=args.mesh)
    cfg = with_petsc(cfg, args.petsc, args.solver)
    memory.check(cfg, "optimize", args.force)
    out = Path(args.out) if args.out is not None else Path("runs") / f"{cfg.name}_area"
    with runlock.hold(out):  # and optimize_case holds each fraction's run folder
        rows = sweep_area(
            cfg, fractions, out, max_iter=args.max_iter, quiet=args.quiet, resume=args.resume
        )
    if MPI.COMM_WORLD.rank == 0 and not args.quiet:
        best = max(rows, key=lambda r: r["displacement_mm"])
        print(
            f"largest displacement at f = {best['area_fraction_target']:.2f}: "
            f"{best['displacement_mm']:.4f} mm; files in {out}/: {AREA_CSV} {AREA_PNG}"
        )
    return 0
