"""``solve --history``: a viscoelastic membrane under a voltage history, each target's
displacement against time (CSV and a plot in ``--out``, a table or JSON on stdout)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from dea_fenicsx.config import ConfigError
from dea_fenicsx.config.history import parse_histories, time_grid


def check_arguments(args, cfg) -> None:
    """Refuse what ``--history`` cannot do (exit status 2), before anything is built."""
    if not cfg.branches:
        raise ConfigError(
            "--history: the material must be viscoelastic (material.preset, or "
            "material.branch_moduli_kPa with material.relaxation_times_s)"
        )
    if args.voltage is not None or args.critical:
        raise ConfigError("--history must come without --voltage and --critical")
    if args.hold is not None and not (math.isfinite(args.hold) and args.hold > 0):
        raise ConfigError(f"--hold {args.hold:g}: must be a positive time (s)")
    if args.fields_at is not None:
        if args.out is None:
            raise ConfigError("--fields-at writes fields.xdmf: it needs --out DIR")
        field_times(args)


def field_times(args) -> list[float]:
    """The times of ``--fields-at`` (s), each in [0, --until].

    Raises:
        ConfigError: naming ``--fields-at``.
    """
    try:
        times = [float(t) for t in args.fields_at.split(",")]
    except ValueError:
        times = []
    if not times or not all(math.isfinite(t) and 0 <= t <= args.until for t in times):
        raise ConfigError(
            f"--fields-at {args.fields_at}: must be times (s) separated by commas, each in "
            f"[0, --until = {args.until:g}]"
        )
    return times


class FieldSeries:
    """``on_step`` of ``march``: ``fields.xdmf``, the displacement ``u_mm`` (prestretch
    included), ``u_induced_mm`` and ``lambda3`` at the steps nearest the chosen times."""

    def __init__(self, state, path: Path, wanted: list[float], times: np.ndarray) -> None:
        import dolfinx.io

        self.state = state
        steps = np.concatenate([[0.0], times])
        self.at = {float(steps[np.argmin(np.abs(steps - t))]) for t in wanted}
        self.xdmf = dolfinx.io.XDMFFile(state.comm, str(path), "w")
        self.xdmf.write_mesh(state.mesh)

    def __call__(self, t: float) -> None:
        """Write the state at ``t`` if it is a chosen step (collective)."""
        import ufl

        from dea_fenicsx.app.post import cellwise, nodal, prestretched_split

        if t not in self.at:
            return
        st = self.state
        u, lam3 = ufl.split(st.w)
        (u_pre, _), _ = prestretched_split(st)
        for f in (
            nodal(st, 1e3 * u, "u_mm"),
            nodal(st, 1e3 * (u - u_pre), "u_induced_mm"),
            cellwise(st, lam3, "lambda3"),
        ):
            self.xdmf.write_function(f, t)

    def close(self) -> None:
        """Close the file."""
        self.xdmf.close()


def voltage_columns(cfg) -> list[str]:
    """``voltage_kV``, or ``voltage_<name>_kV`` per electrode."""
    if cfg.electrodes:
        return [f"voltage_{e.name}_kV" for e in cfg.electrodes]
    return ["voltage_kV"]


def write_csv(path: Path, response, cfg, energies: dict[str, list[float]]) -> None:
    """``t_s, voltage(s)_kV, target_<i>_mm ..., <energy>_mJ ...`` per time (rank 0)."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        targets = [f"target_{i}_mm" for i in range(len(cfg.targets))]
        w.writerow(["t_s", *voltage_columns(cfg), *targets, *energies])
        rows = zip(response.times, response.voltages, response.displacements, strict=True)
        for k, (t, v, d) in enumerate(rows):
            w.writerow(
                [f"{t:.9g}", *[f"{x / 1e3:.9g}" for x in np.atleast_1d(v)]]
                + [f"{x * 1e3:.9g}" for x in d]
                + [f"{e[k]:.9g}" for e in energies.values()]
            )


def write_plot(path: Path, response, title: str) -> None:
    """Each target's displacement (mm) against time (s), the voltage on the right axis."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4), dpi=100, layout="constrained")
    ax = fig.add_subplot()
    disp = 1e3 * np.array(response.displacements)
    for i in range(disp.shape[1]):
        ax.plot(response.times, disp[:, i], label=f"target {i}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("displacement along the target direction (mm)")
    ax.set_title(title)
    ax.legend(loc="upper left")
    right = ax.twinx()
    volts = np.array(response.voltages, dtype=float).reshape(len(response.times), -1) / 1e3
    for k, style in zip(range(volts.shape[1]), ["k:", "k-.", "k--", "k:"] * 8, strict=False):
        right.plot(response.times, volts[:, k], style, lw=1)
    right.set_ylabel("voltage (kV), dotted" + (" / dash-dotted ..." if volts.shape[1] > 1 else ""))
    fig.savefig(path)


def run(args, cfg, phi, name: str, comm) -> tuple[dict, object]:
    """March the design ``phi`` through ``--history`` to ``--until`` in steps of ``--dt``.

    Returns:
        The JSON record (mm, kV, s) and the time response.
    """
    from dea_fenicsx.cases import intuitive_electrodes
    from dea_fenicsx.optim.analysis import Problem
    from dea_fenicsx.state.timeenergy import EnergyBudget
    from dea_fenicsx.state.timestep import march

    history = parse_histories(args.history, tuple(e.name for e in cfg.electrodes))
    times = time_grid(args.until, args.dt)
    problem = Problem.build(cfg, comm)
    if cfg.electrodes:
        problem.set_levelsets(intuitive_electrodes(cfg, problem.grid) if phi is None else phi)
    else:
        problem.set_levelset(problem.intuitive() if phi is None else phi)
    budget = EnergyBudget(problem.state)
    series = None
    if args.fields_at is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        series = FieldSeries(problem.state, args.out / "fields.xdmf", field_times(args), times)

    def on_step(t: float) -> None:
        budget(t)
        if series is not None:
            series(t)

    try:
        response = march(problem.state, history, times, on_step=on_step, hold=args.hold)
    finally:
        if series is not None:
            series.close()
    record = {
        "case": cfg.name,
        "design": name,
        "history": " ".join(args.history),
        "times_s": response.times,
        "voltages_kV": (np.array(response.voltages) / 1e3).tolist(),
        "displacements_mm": (1e3 * np.array(response.displacements)).T.tolist(),
        "fixed_point_iterations": response.iterations,
        "snes_iterations": response.snes_iterations,
        "hold_s": args.hold,
        **budget.as_dict(),
    }
    if args.out is not None and comm.rank == 0:
        args.out.mkdir(parents=True, exist_ok=True)
        write_csv(args.out / "history.csv", response, cfg, budget.as_dict())
        title = f"{cfg.name} {name}: {' '.join(args.history)}"
        write_plot(args.out / "history.png", response, title)
    return record, response


def write_responses(path: Path, curves: dict, cfg) -> None:
    """The summed directional displacement (mm) of each design's ``TimeResponse`` against
    time (s), one curve per design, the objective's window shaded."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4), dpi=100, layout="constrained")
    ax = fig.add_subplot()
    for name, response in curves.items():
        disp = 1e3 * np.array(response.displacements).sum(axis=1)
        ax.plot(response.times, disp, label=name)
    _objective_marks(ax, cfg.time, range(len(cfg.targets)))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("summed target displacement (mm)")
    ax.set_title(f"{cfg.name}: {cfg.time.spec}, {objective_words(cfg.time)}")
    ax.legend(loc="lower right")
    fig.savefig(path)


def objective_words(spec) -> str:
    """What a ``TimeObjective`` measures, for a title: ``objective at 1 s``, ``objective:
    mean over 0.5-1 s``, ``objective: RMS error to the trajectory over 0-1 s``."""
    window = f"{spec.start:g}-{spec.end:g} s"
    if spec.objective == "mean":
        return f"objective: mean over {window}"
    if spec.objective == "track":
        return f"objective: RMS error to the trajectory over {window}"
    return f"objective at {spec.end:g} s"


def time_labels(cfg) -> tuple[str, str]:
    """The title and the objective's axis label of a plot of a design for a time's objective
    (``sweep area``): its history and what it measures, not the voltage's equilibrium (the
    area sweep of a step:3 design at 1 s read 'rect-step, 3 kV' and 'sum of directional
    displacements', a track objective's minus an RMS error so too)."""
    spec = cfg.time
    what = (
        "minus the RMS error to the trajectory"
        if spec.objective == "track"
        else "summed directional displacement"
    )
    return f"{cfg.name}: {spec.spec}, {objective_words(spec)}", f"objective: {what} (mm)"


def _objective_marks(ax, spec, targets) -> None:
    """The objective's time (``at``) or window (``mean``, ``track``) on a response plot, and
    the ``track`` objective's wanted trajectory summed over ``targets`` (dashed)."""
    if spec.objective == "at":
        ax.axvline(spec.end, color="0.5", ls="--", lw=1, label="objective time")
        return
    ax.axvspan(spec.start, spec.end, color="0.9", label="objective window")
    if spec.objective == "track":
        times = np.concatenate([[0.0], spec.times()])
        wanted = 1e3 * spec.wanted()[:, list(targets)].sum(axis=1)
        ax.plot(times, wanted, color="k", ls="--", lw=1, label="wanted")


def write_case_responses(path: Path, curves: dict, cfg) -> None:
    """Each load case's summed directional displacement of its targets (mm) against time,
    one panel per case, one curve per design (``curves``: design -> responses per case)."""
    from matplotlib.figure import Figure

    cases = cfg.load_cases
    fig = Figure(figsize=(4.5 * len(cases), 3.8), dpi=100, layout="constrained")
    axes = fig.subplots(1, len(cases), squeeze=False)[0]
    for k, (ax, case) in enumerate(zip(axes, cases, strict=True)):
        for name, responses in curves.items():
            disp = 1e3 * np.array(responses[k].displacements)[:, list(case.targets)]
            ax.plot(responses[k].times, disp.sum(axis=1), label=name)
        _objective_marks(ax, cfg.time, case.targets)
        ax.set_title(f"load case {case.name}")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("summed target displacement (mm)")
        ax.legend(loc="lower right")
    fig.suptitle(
        f"{cfg.name}: {cfg.time.spec} (each electrode to its load case's voltage), "
        f"{objective_words(cfg.time)}"
    )
    fig.savefig(path)


def marched_responses(response, out: Path, phi, intuitive_phi, cfg, comm) -> None:
    """``response.png`` of one electrode: the optimised design ``phi`` and the intuitive
    one marched by ``response`` (``optim.timeobjective.TimeResponseObjective``), as
    ``optimize`` and ``report`` draw it. Collective; rank 0 writes."""
    import logging

    curves = {}
    for name, p in (("optimized", phi), ("intuitive", intuitive_phi)):
        response.march(p)
        curves[name] = response.response
    if comm.rank == 0:
        write_responses(Path(out) / "response.png", curves, cfg)
        logging.getLogger(__name__).info("wrote to %s/: response.png", out)


def marched_case_responses(objective, out: Path, phis, intuitive_phis, cfg, comm) -> None:
    """``response.png`` of several electrodes: every load case of the two designs marched
    by the optimiser's ``objective``. Collective; rank 0 writes."""
    import logging

    curves = {}
    for name, p in (("optimized", phis), ("intuitive", intuitive_phis)):
        objective.march(p)
        curves[name] = [c[0] for c in objective.cases]
    if comm.rank == 0:
        write_case_responses(Path(out) / "response.png", curves, cfg)
        logging.getLogger(__name__).info("wrote to %s/: response.png", out)
