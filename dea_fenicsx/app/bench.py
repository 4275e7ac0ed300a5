"""``dea-fenicsx bench``: seconds per optimisation iteration of a case, as JSON.

For each mesh size the case (Case I by default) is compiled once (``Problem.build``), the
optimiser's own loop (``Optimizer.run``, checkpoint written every iteration as in a real
run) does ``warmup`` iterations that are not counted (first factorisation, caches) and then
``iterations`` timed ones. The pieces of an iteration are timed by wrapping the objects'
methods on the instances, so the benchmark measures the real loop without hooks in it:

- ``state``: ``MembraneState.solve`` (warm-started SNES), with the mean SNES iterations;
- ``adjoint``: ``Adjoint.design_gradient`` (transposed tangent solve, sensitivity vector);
- ``gradient``: ``Optimizer._measure`` (areas, scaling) and the mesh -> grid transpose of
  ``Adjoint.grid_gradient`` beyond the adjoint, plus the grid -> mesh projection of the
  level set;
- ``levelset``: ``ProjectedStep.density`` (extension), ``ProjectedStep.project``
  (multiplier search), ``ProjectedStep.move`` (Hamilton-Jacobi) and
  ``levelset.reinitialize``;
- ``io``: ``Optimizer._checkpoint`` (rank 0 writes the checkpoint atomically);
- ``other``: the remainder of the iteration (bookkeeping in the loop).

Times are wall-clock seconds (``*_cpu_s``: CPU seconds of the process, which a busy shared
machine disturbs less); under MPI every iteration counts with its slowest rank. The medians
of the parts need not add up to the median iteration.
"""

from __future__ import annotations

import functools
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

PARTS = ("state", "adjoint", "gradient", "levelset", "io", "other")


class _Timers:
    """Per-iteration accumulators of wall time by part, filled by method wrappers."""

    def __init__(self) -> None:
        self.acc: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self.solves = 0
        self.snes = 0
        self.advections = 0  # ``ProjectedStep.move`` calls (HJ advections)
        self.searches = 0  # ``ProjectedStep.project`` calls (multiplier searches)
        self._depth: dict[str, int] = {}

    def wrap(self, obj, name: str, part: str, on_result=None) -> None:
        """Replace ``obj.name`` (on the instance or module) by a timed call."""
        if not hasattr(obj, name):
            # a renamed method would leave its part at zero without a word
            raise AttributeError(f"bench: {type(obj).__name__} has no method {name} to time")
        fn = getattr(obj, name)

        @functools.wraps(fn)
        def timed(*args, **kwargs):
            depth = self._depth.get(part, 0)
            self._depth[part] = depth + 1
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                result = fn(*args, **kwargs)
            finally:
                self._depth[part] = depth
                if depth == 0:  # recursion/nesting of the same part counts once
                    self.acc[part] = self.acc.get(part, 0.0) + time.perf_counter() - t0
                    self.cpu[part] = self.cpu.get(part, 0.0) + time.process_time() - c0
            if on_result is not None:
                on_result(result)
            return result

        setattr(obj, name, timed)

    def take(self) -> tuple[dict[str, float], dict[str, float]]:
        acc, self.acc = self.acc, {}
        cpu, self.cpu = self.cpu, {}
        return acc, cpu


def _split(accs: list[dict[str, float]], totals: np.ndarray) -> dict[str, np.ndarray]:
    """Per-iteration times of ``PARTS`` from the wrapper accumulators."""
    k = len(accs)
    parts = {p: np.zeros(k) for p in PARTS}
    for i, a in enumerate(accs):
        parts["state"][i] = a.get("state", 0.0)
        parts["adjoint"][i] = a.get("adjoint", 0.0)
        # the objective, transposed transfer and area terms, plus the grid -> mesh projection
        parts["gradient"][i] = (
            a.get("evaluate", 0.0) - a.get("adjoint", 0.0) + a.get("projection", 0.0)
        )
        parts["levelset"][i] = a.get("levelset", 0.0)
        parts["io"][i] = a.get("io", 0.0)
        parts["other"][i] = max(totals[i] - sum(parts[p][i] for p in PARTS[:-1]), 0.0)
    return parts


def _max_over_ranks(comm: MPI.Comm, a: np.ndarray) -> np.ndarray:
    out = np.empty_like(a)
    comm.Allreduce(np.ascontiguousarray(a), out, op=MPI.MAX)
    return out


def _count(timers: _Timers, name: str, result) -> None:
    setattr(timers, name, getattr(timers, name) + 1)


def _count_snes(timers: _Timers, info) -> None:
    timers.solves += 1
    timers.snes += int(getattr(info, "snes_iterations", 0))


def _bench_config(case: str, n: int, total: int, changed: dict):
    """The case at ``n`` elements per side, running exactly ``total`` iterations, with the
    command line's ``grid``, ``diagonal``, ``petsc`` and ``solver`` where given."""
    from dea_fenicsx import config

    cfg = config.load(case)
    opt = {**cfg.optimization, "max_iter": total, "min_iter": total}
    changes = {"mesh_n": n, "optimization": opt}
    if changed["grid"] is not None:
        changes["grid_n"] = changed["grid"]
    if changed["diagonal"] is not None:
        changes["diagonal"] = changed["diagonal"]
    if changed["petsc"]:
        changes["petsc_options"] = {**cfg.petsc_options, **changed["petsc"]}
    if changed["solver"]:
        changes["strategies"] = {**cfg.strategies, **changed["solver"]}
    return config.replace(cfg, **changes)


def _instrument(problem, optimizer) -> _Timers:
    """Time the parts of an iteration by wrapping the methods that do them."""
    from dea_fenicsx import levelset

    timers = _Timers()
    timers.wrap(problem, "set_levelset", "projection")
    timers.wrap(problem.state, "solve", "state", on_result=functools.partial(_count_snes, timers))
    timers.wrap(optimizer.adjoint, "design_gradient", "adjoint")
    timers.wrap(optimizer, "_measure", "evaluate")
    # the mesh -> grid transpose after the adjoint (outside ``_measure``)
    timers.wrap(optimizer.adjoint, "grid_gradient", "evaluate")
    step = optimizer.projection
    timers.wrap(step, "density", "levelset")
    count = functools.partial(_count, timers)
    timers.wrap(step, "project", "levelset", on_result=functools.partial(count, "searches"))
    timers.wrap(step, "move", "levelset", on_result=functools.partial(count, "advections"))
    timers.wrap(optimizer, "_checkpoint", "io")
    timers.wrap(levelset, "reinitialize", "levelset")
    return timers


class _Clock:
    """The rows of the timed iterations: wall and CPU time, the parts' times and the
    counters of each iteration, from its start (``start``) to its history row
    (``callback``)."""

    def __init__(self, timers: _Timers, state, adjoint) -> None:
        self.timers, self.state, self.adjoint = timers, state, adjoint
        self.rows: list[dict] = []
        self.last_cpu = time.process_time()
        self.last = time.perf_counter()
        self.tangents = 0  # state_factorisations() at the start of the iteration
        self.adjoint_start = self.adjoint_counts()  # at the start of the first iteration

    def state_factorisations(self) -> int:
        # the state's tangent assemblies less the adjoint's fallback refactorisations
        return self.state.jacobian_assemblies - self.adjoint.factorisations

    def adjoint_counts(self) -> tuple[int, int]:
        return self.adjoint.krylov_iterations, self.adjoint.factorisations

    def callback(self, row: dict, phi: np.ndarray) -> None:
        now = time.perf_counter()
        cpu = time.process_time()
        timers = self.timers
        acc, acc_cpu = timers.take()
        self.rows.append(
            {
                "wall": now - self.last,
                "cpu": cpu - self.last_cpu,
                "acc": acc,
                "acc_cpu": acc_cpu,
                "solves": timers.solves,
                "advections": timers.advections,
                "searches": timers.searches,
                "snes": timers.snes,
                "tangents": self.state_factorisations() - self.tangents,
                "adjoint": self.adjoint_counts(),
                "objective_mm": float(row.get("objective_mm", np.nan)),
            }
        )
        timers.solves = timers.snes = timers.advections = timers.searches = 0
        self.tangents = self.state_factorisations()
        self.last_cpu = time.process_time()
        self.last = time.perf_counter()

    def start(self) -> None:
        # the intuitive reference solve precedes the first iteration: not an iteration
        timers = self.timers
        timers.take()
        timers.solves = timers.snes = timers.advections = timers.searches = 0
        self.tangents = self.state_factorisations()
        self.adjoint_start = self.adjoint_counts()
        self.last_cpu = time.process_time()
        self.last = time.perf_counter()

    def start_after(self, record):
        """``record`` (``Problem.record``, after the reference solve), then ``start``."""

        @functools.wraps(record)
        def record_then_start(*args, **kwargs):
            result = record(*args, **kwargs)
            self.start()
            return result

        return record_then_start


def bench_mesh(
    case: str,
    n: int,
    iterations: int,
    warmup: int,
    grid: int | None,
    comm: MPI.Comm,
    workdir: Path,
    petsc: dict | None = None,
    diagonal: str | None = None,
    solver: dict | None = None,
) -> dict:
    """Benchmark one mesh size; the returned dict is identical on every rank."""
    from dea_fenicsx import levelset
    from dea_fenicsx.optim import Optimizer
    from dea_fenicsx.optim.analysis import Problem

    total = warmup + iterations
    changed = {"grid": grid, "diagonal": diagonal, "petsc": petsc, "solver": solver}
    cfg = _bench_config(case, n, total, changed)
    t0 = time.perf_counter()
    problem = Problem.build(cfg, comm)
    build_s = time.perf_counter() - t0
    optimizer = Optimizer(problem)
    reinitialize = levelset.reinitialize
    timers = _instrument(problem, optimizer)
    clock = _Clock(timers, problem.state, optimizer.adjoint)
    # ``Problem.record`` follows the reference solve inside ``run``: the clock starts there
    problem.record = clock.start_after(problem.record)
    clock.last_cpu = time.process_time()
    t0 = clock.last = time.perf_counter()
    try:
        result = optimizer.run(out=workdir / f"mesh{n}", max_iter=total, callback=clock.callback)
    finally:
        levelset.reinitialize = reinitialize
    run_s = time.perf_counter() - t0
    record = _medians(comm, clock, warmup)
    record.update(
        n=n,
        cells=problem.state.ncells(),
        dofs=problem.state.ndofs(),
        grid=list(problem.grid.shape),
        build_s=comm.allreduce(build_s, op=MPI.MAX),
        run_s=comm.allreduce(run_s, op=MPI.MAX),
        stop_reason=result.reason,
        # the defaults that depend on the mesh (CHOLMOD's factorisation) with the config's
        petsc_options={**problem.state.solver.petsc_defaults, **cfg.petsc_options},
    )
    rss_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    record["peak_rss_mib"] = comm.allreduce(rss_mib, op=MPI.SUM)
    return {key: record[key] for key in RECORD_KEYS}


#: The keys of a mesh's benchmark record, in their order in the JSON.
RECORD_KEYS = (
    "n cells dofs grid build_s run_s iterations median_s min_s mean_s median_cpu_s "
    "iterations_per_s split_median_s split_median_cpu_s split_median_s_by_rank state_solves "
    "snes_iterations_mean tangent_factorisations_mean chord_steps_mean "
    "adjoint_krylov_iterations_mean adjoint_factorisations_mean multiplier_searches_mean "
    "advections_mean objective_mm stop_reason petsc_options peak_rss_mib"
).split()


def _medians(comm: MPI.Comm, clock: _Clock, warmup: int) -> dict:
    """The timed iterations' (after ``warmup``) times, each with its slowest rank, and
    their counters per iteration."""
    rows = clock.rows
    timed = rows[warmup:]
    k = len(timed)
    nan = float("nan")
    walls = np.array([r["wall"] for r in timed])
    cpus = np.array([r["cpu"] for r in timed])
    parts = _split([r["acc"] for r in timed], walls)
    parts_cpu = _split([r["acc_cpu"] for r in timed], cpus)
    # each rank's own medians, before the slowest rank's are taken: a part that does not
    # shrink with the ranks (a serial or repeated one) shows as equal on every rank
    own = {p: float(np.median(parts[p])) if k else nan for p in PARTS}
    by_rank = comm.allgather({"wall": float(np.median(walls)) if k else nan, **own})
    # every iteration counts with its slowest rank
    walls = _max_over_ranks(comm, walls)
    cpus = _max_over_ranks(comm, cpus)
    for p in PARTS:
        parts[p] = _max_over_ranks(comm, parts[p])
        parts_cpu[p] = _max_over_ranks(comm, parts_cpu[p])
    total = {key: sum(r[key] for r in timed) for key in ("solves", "advections", "searches")}
    solves, snes = total["solves"], sum(r["snes"] for r in timed)
    factorised = sum(r["tangents"] for r in timed)
    # the adjoint's counters are cumulative: their growth over the timed iterations
    before = rows[warmup - 1]["adjoint"] if warmup > 0 else clock.adjoint_start
    after = timed[-1]["adjoint"] if k else before
    med = float(np.median(walls)) if k else nan
    return {
        "iterations": k,
        "median_s": med,
        "min_s": float(np.min(walls)) if k else nan,
        "mean_s": float(np.mean(walls)) if k else nan,
        "median_cpu_s": float(np.median(cpus)) if k else nan,
        "iterations_per_s": 1.0 / med if k and med > 0 else nan,
        "split_median_s": {p: float(np.median(parts[p])) if k else nan for p in PARTS},
        "split_median_cpu_s": {p: float(np.median(parts_cpu[p])) if k else nan for p in PARTS},
        "split_median_s_by_rank": by_rank,
        "state_solves": solves,
        "snes_iterations_mean": snes / solves if solves else nan,
        # Newton steps with a tangent assembled and factorised afresh; the other SNES
        # iterations are chord steps with the last factorisation
        "tangent_factorisations_mean": factorised / solves if solves else nan,
        "chord_steps_mean": (snes - factorised) / solves if solves else nan,
        # adjoint solves: GMRES iterations (each a back-substitution) with the state's
        # factorisation, and refactorisations at the converged state, per iteration
        "adjoint_krylov_iterations_mean": (after[0] - before[0]) / k if k else nan,
        "adjoint_factorisations_mean": (after[1] - before[1]) / k if k else nan,
        # the level-set step: multiplier searches (``ProjectedStep.project``, one per trial
        # design) and HJ advections (``ProjectedStep.move``) per iteration
        "multiplier_searches_mean": total["searches"] / k if k else nan,
        "advections_mean": total["advections"] / k if k else nan,
        "objective_mm": timed[-1]["objective_mm"] if k else nan,
    }


def startup(case: str = "case1") -> dict:
    """Wall time of ``dea-fenicsx solve CASE --json`` in a fresh process (serial).

    ``startup_s`` is that time less the solve itself (the record's ``wall_s`` covers mesh,
    forms and solve): imports, JIT cache look-ups and interpreter start-up.
    """
    cmd = [sys.executable, "-m", "dea_fenicsx", "solve", case, "--json"]
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_"))}
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    total = time.perf_counter() - t0
    if res.returncode != 0:
        return {"command": " ".join(cmd[1:]), "error": res.stderr.strip()[-500:]}
    record = json.loads(res.stdout)
    return {
        "command": "dea-fenicsx solve " + case + " --json",
        "total_s": total,
        "solve_wall_s": record["wall_s"],
        "startup_s": total - record["wall_s"],
    }


def run(
    meshes: list[int],
    iterations: int = 10,
    warmup: int = 2,
    grid: int | None = None,
    case: str = "case1",
    with_startup: bool = False,
    comm: MPI.Comm = MPI.COMM_WORLD,
    petsc: dict | None = None,
    diagonal: str | None = None,
    solver: dict | None = None,
) -> dict:
    """Benchmark the optimisation iteration at each mesh size; the JSON-ready record.

    ``petsc`` adds PETSc options (without prefix) to the case's ``solver.petsc`` table,
    ``solver`` strategies to its ``[solver]`` keys; ``diagonal`` replaces the case's
    ``mesh.diagonal``.
    """
    import dolfinx
    from petsc4py import PETSc

    from dea_fenicsx import __version__, config
    from dea_fenicsx.state import default_petsc_options

    cfg = config.load(case)
    with tempfile.TemporaryDirectory(prefix="dea-bench-") as tmp:
        workdir = Path(comm.bcast(tmp if comm.rank == 0 else None, root=0))
        out = [
            bench_mesh(case, n, iterations, warmup, grid, comm, workdir, petsc, diagonal, solver)
            for n in meshes
        ]
        comm.barrier()
    cfg = config.replace(
        cfg,
        petsc_options={**cfg.petsc_options, **(petsc or {})},
        strategies={**cfg.strategies, **(solver or {})},
    )
    options = cfg.petsc_options  # the state's strategies moved out of them
    record = {
        "benchmark": "optimisation iteration",
        "case": cfg.name,
        "voltage_kV": cfg.voltage / 1e3,
        "mpi_size": comm.size,
        "iterations": iterations,
        "warmup": warmup,
        "mesh_diagonal": diagonal or cfg.diagonal,
        "petsc_options": {
            **default_petsc_options(comm, cfg),
            **options,
        },
        "solver": cfg.strategies,
        "petsc_prefix": cfg.petsc_prefix,
        "meshes": out,
        "versions": {
            "dea_fenicsx": __version__,
            "dolfinx": dolfinx.__version__,
            "petsc": ".".join(str(v) for v in PETSc.Sys.getVersion()),
            "python": platform.python_version(),
        },
        "machine": {"cpus": os.cpu_count(), "processor": platform.machine()},
    }
    if with_startup and comm.rank == 0:
        record["startup"] = startup(case)
    return record


#: The settings of ``bench --quality`` alone (``quality.run``'s keywords, the flags' names).
QUALITY_FLAGS = ("generated", "seed", "cases", "modes")


def check_modes(args) -> None:
    """Refuse flags of the other mode of ``bench``, which it would ignore silently.

    Raises:
        ConfigError: ``--cases``, ``--generated``, ``--seed`` or ``--modes`` without
            ``--quality``, or ``--time-steps`` or ``--startup`` with it.
    """
    from dea_fenicsx.config import ConfigError

    quality = getattr(args, "quality", False)
    for k in QUALITY_FLAGS:
        if not quality and getattr(args, k, None) is not None:
            raise ConfigError(f"bench --{k}: only with --quality")
    for k in ("time_steps", "startup"):
        if quality and getattr(args, k, None):
            raise ConfigError(f"bench --{k.replace('_', '-')}: not with --quality")


def main(args) -> int:
    """The ``bench`` subcommand (arguments from ``cli``)."""
    from dea_fenicsx import config
    from dea_fenicsx.app.options import parse_options, with_petsc

    comm = MPI.COMM_WORLD
    petsc = parse_options(getattr(args, "petsc", None))
    solver = getattr(args, "solver", None)
    # checked at once, named as the command line's (``app.options.with_petsc``)
    checked = with_petsc(config.load(args.case), args.petsc, solver)
    solver = checked.strategies if solver else None
    if getattr(args, "quality", False):
        return _quality(args, comm, petsc, solver)
    record = run(
        list(args.mesh),
        iterations=args.iterations,
        warmup=args.warmup,
        grid=args.grid,
        case=args.case,
        with_startup=args.startup,
        comm=comm,
        petsc=petsc,
        diagonal=args.diagonal,
        solver=solver,
    )
    emit(record, args.json, comm)
    return 0


def _quality(args, comm: MPI.Comm, petsc: dict | None = None, solver: dict | None = None) -> int:
    """``bench --quality``: JSON records and the Markdown table of ``quality.run``."""
    import shutil

    from dea_fenicsx.app import maskcheck
    from dea_fenicsx.optim import quality

    changes = {"mesh_n": args.mesh[0], "petsc": petsc, "solver": solver}
    if args.grid is not None:
        changes["grid_n"] = args.grid
    # the designs are scored by their masks, as optimize scores them (written, read back)
    folder = Path(comm.bcast(tempfile.mkdtemp() if comm.rank == 0 else None, root=0))

    def score(problem, phi, name: str) -> dict:
        return maskcheck.score_design(problem, folder, phi, f"mask_{name}")

    try:
        # the flags left out keep quality.run's defaults (the parser's are None: given or not)
        given = {k: getattr(args, k) for k in QUALITY_FLAGS if getattr(args, k) is not None}
        rows = quality.run(score=score, **given, **changes)
    finally:
        comm.barrier()
        if comm.rank == 0:
            shutil.rmtree(folder, ignore_errors=True)
    if comm.rank == 0:
        text = json.dumps({"benchmark": "quality", "mpi_size": comm.size, "runs": rows}, indent=2)
        print(text)
        print(quality.table(rows))
        if args.json:
            Path(args.json).write_text(text + "\n")
    return 0


def emit(record: dict, path: str | None, comm: MPI.Comm) -> None:
    """Print a benchmark's JSON record and, with ``path``, write it there (rank 0)."""
    if comm.rank == 0:
        text = json.dumps(record, indent=2)
        print(text)
        if path:
            Path(path).write_text(text + "\n")
