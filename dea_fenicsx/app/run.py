"""One optimisation run of a case, with its files: the ``optimize`` subcommand's work, for
one electrode or several (``[[electrodes]]``: what differs is ``app.designs``).

Writes to the run folder (rank 0, atomically): ``history.csv``, ``levelset.npz``
(``levelsets.npz`` with several electrodes), ``result.json`` and, during the run,
``checkpoint.npz`` (and ``snapshots.npz`` for the animation). The design files are written
as soon as the optimisation loop ends, before the final solves and the verification. If a
state solve diverges where the run cannot go on, the last converged state is written
(``last_converged.xdmf``, ``failure.json``) and the error names them. No NaN or Inf
reaches a result file.
"""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from mpi4py import MPI

from dea_fenicsx.app import interrupt, runlock
from dea_fenicsx.app.designs import (
    CONTOUR,
    MASK,
    RunKind,
    conforming_or_error,
    improvement,
    kind_of,
    mm_text,
    scored_or_error,
    sharp_or_errors,
)
from dea_fenicsx.app.starts import Start, best_start, start_designs
from dea_fenicsx.base import checkpoint
from dea_fenicsx.config import Config, petsc_files
from dea_fenicsx.optim import OptimizationResult, levels
from dea_fenicsx.optim.analysis import Problem
from dea_fenicsx.state import MembraneState, SolverDivergedError


def _progress(comm: MPI.Comm, total: int, quiet: bool):
    """``logs.progress`` on rank 0 (None elsewhere or when quiet)."""
    if quiet:
        return None
    from dea_fenicsx.base import logs

    return logs.progress(total, "optimize", comm=comm)


FAILURE_JSON = "failure.json"
LAST_CONVERGED = "last_converged.xdmf"


def finite(data, where: str = "", bad: list | None = None):
    """A copy of JSON-like ``data`` with NaN/Inf floats replaced by None (listed in ``bad``)."""
    bad = [] if bad is None else bad
    if isinstance(data, dict):
        return {k: finite(v, f"{where}.{k}" if where else str(k), bad) for k, v in data.items()}
    if isinstance(data, list | tuple):
        return [finite(v, f"{where}[{i}]", bad) for i, v in enumerate(data)]
    if isinstance(data, float | np.floating) and not math.isfinite(data):
        bad.append(where)
        return None
    return data


def save_failure(problem: Problem, out: Path, err: SolverDivergedError, stage: str):
    """Write the last converged state and what failed to ``out``; return ``err`` re-worded.

    The state solver keeps the last converged state on divergence, so ``last_converged.xdmf``
    is the membrane at ``err.voltage_reached``. Collective.
    """
    from dea_fenicsx.app import post

    st = problem.state
    comm = st.comm
    details = {
        "stage": stage,
        "error": str(err),
        "voltage_reached_kV": err.voltage_reached / 1e3,
        "voltage_tried_kV": err.voltage_tried / 1e3,
        "converged_reason": err.reason,
        "snes_iterations": int(err.iterations),
    }
    ok = comm.allreduce(bool(np.all(np.isfinite(st.w.x.array))), op=MPI.LAND)
    if ok:
        post.write_xdmf(st, out / LAST_CONVERGED)
        details["state"] = LAST_CONVERGED
        if st.u_pre_targets is not None:
            details["targets_displacement_mm"] = (st.target_displacements() * 1e3).tolist()
            details["objective_mm"] = -st.objective() * 1e3
    if comm.rank == 0:
        checkpoint.write_json(out / FAILURE_JSON, finite(details))
    saved = f"last converged state in {out / LAST_CONVERGED}, " if ok else ""
    err.args = (f"{err}; {stage}; {saved}details in {out / FAILURE_JSON}",)
    return err


def _cannot_start(cfg: Config, err: SolverDivergedError) -> str:
    """Why the optimisation cannot start, and what would (a ramp that ended below)."""
    reached, asked = err.voltage_reached / 1e3, cfg.voltage / 1e3
    more = f": no equilibrium beyond {reached:.4g} kV of the {asked:g} kV asked (a lower --voltage)"
    return "the optimisation cannot start" + (more if asked - reached > 1e-3 else "")


def _optimise(
    kind: RunKind,
    out: Path,
    resume: bool,
    max_iter: int | None,
    quiet: bool,
    phi0: np.ndarray | None = None,
    desc: str = "optimize",
    callback: Callable[[dict, MembraneState, np.ndarray], None] | None = None,
    continuation: float | None = None,
) -> OptimizationResult:
    """One optimisation from ``phi0`` with its checkpoint in ``out``; its design files.

    ``callback`` gets every accepted iteration's history row, solved state and design;
    ``continuation``: the start's ``design.feature_continuation`` (None: the config's).
    """
    problem, comm = kind.problem, kind.comm
    total = problem.cfg.optimization["max_iter"] if max_iter is None else max_iter
    total *= max(1, len(problem.cfg.optimization["levels"]))  # max_iter holds at each level
    bar = _progress(comm, total, quiet)
    if bar is not None:
        bar.set_description(desc)

    def show(row: dict, phi: np.ndarray) -> None:
        if callback is not None:
            callback(row, problem.state, phi)
        if bar is not None:
            bar.update(row["iteration"] + 1 - bar.n)  # a resumed run counts on from its rows
            bar.set_postfix(
                J=f"{row['objective_mm']:.4f} mm",
                f=f"{row['area_fraction']:.3f}",
                s=f"{row['step_s']:.2f}",
            )

    def build(cfg: Config):  # a coarser level's optimiser (``optimization.levels``)
        return kind_of(cfg)(Problem.build(cfg, comm)).optimizer(continuation)

    try:
        result: OptimizationResult = levels.run(
            kind.optimizer(continuation),
            build,
            phi0=phi0,
            out=out,
            resume=resume,
            max_iter=max_iter,
            callback=show,
            should_stop=lambda: bool(interrupt.requested(comm)),
        )
    except SolverDivergedError as err:
        raise save_failure(problem, out, err, _cannot_start(problem.cfg, err)) from None
    finally:
        if bar is not None:
            bar.close()
    # the design is safe before anything else can fail
    kind.write_design(out, result)
    return result


def _interrupted(
    kind: RunKind,
    out: Path,
    result: OptimizationResult,
    start: int | None = None,
    best: tuple[int, OptimizationResult] | None = None,
) -> interrupt.Interrupted:
    """``result.json`` of an interrupted run (``"reason": "interrupted"``, the best design so
    far) and the error that says how to resume. Collective; the design files are written.

    ``start``: the start of a multi-start run ``result`` is, interrupted; ``best``: the
    index and result of the start whose design was written as the best so far.
    """
    cfg, comm = kind.cfg, kind.comm
    signum = interrupt.requested(comm) or 2  # no signal: the loop was told to stop (SIGINT)
    name = signal.Signals(signum).name
    saved = result if best is None else best[1]
    hist = saved.history
    row = hist[saved.best_iteration] if saved.best_iteration >= 0 else (hist or [None])[-1]
    command = interrupt.resume_command(["dea-fenicsx", "optimize", cfg.name, "--out", str(out)])
    record = {
        "case": cfg.name,
        "reason": "interrupted",
        "signal": name,
        "converged": False,
        "iterations": result.iterations,
        "best_iteration": saved.best_iteration,
        "objective_mm": None if row is None else row["objective_mm"],
        "area_fraction": None if row is None else row["area_fraction"],
        **kind.targets(),
        "resume": command,
    }
    where = whose = ""
    if start is not None:
        record["start"] = start
        where = f" in start {start}"
    if best is not None:
        record["best_start"] = best[0]
        whose = f" (start {best[0]}'s)"
    if comm.rank == 0:
        checkpoint.write_json(out / "result.json", finite(record))
    return interrupt.Interrupted(
        signum,
        f"interrupted by {name}{where} after {result.iterations} iterations; the best design so "
        f"far{whose} is in {out / kind.design_file} (history.csv, result.json, checkpoint.npz "
        f"beside it); continue with: {command}",
    )


def _start_interrupted(
    kind: RunKind, out: Path, i: int, result: OptimizationResult, done: list
) -> interrupt.Interrupted:
    """Start ``i`` of a multi-start run interrupted (``result`` its own): the best design so
    far written to ``out`` and ``_interrupted``'s error. That is the best finished start's
    (``done``: the earlier starts' ``_run_start`` triples), scored as ``_multi_start``
    scores them, when one finished: start i's unfinished design, not scored, replaced the
    better finished ones (a run stopped early in start 2 saved its initial design)."""
    ran = [k for k, (res, _, _) in enumerate(done) if res is not None]
    b = best_start([summary for _, _, summary in done], ran) if ran else i
    saved = done[b][0] if ran else result
    kind.write_design(out, saved)
    return _interrupted(kind, out, result, start=i, best=(b, saved))


def _run_start(
    kind: RunKind, out: Path, i: int, start: Start, args: tuple, verify: bool, done: list
) -> tuple[OptimizationResult | None, dict | None, dict]:
    """Start ``i`` of a multi-start run in ``out/starts/<i>``: its result (None if it
    cannot run), its conforming solve (None without ``verify``) and its summary; ``done``:
    the earlier starts' (for the best design so far, should it be interrupted)."""
    label, phi0, continuation = start
    comm = kind.comm
    sub = out / "starts" / f"{i}"
    if comm.rank == 0:
        sub.mkdir(parents=True, exist_ok=True)
        (sub / FAILURE_JSON).unlink(missing_ok=True)
    comm.barrier()
    summary: dict = {"start": i, "initial": label}
    resume, max_iter, quiet, callback = args
    try:
        res = _optimise(
            kind, sub, resume, max_iter, quiet, phi0, f"start {i}", callback, continuation
        )
        if res.reason == "interrupted":
            raise _start_interrupted(kind, out, i, res, done)
        rec = kind.cold_record(res.phi, f"start {i}")
    except SolverDivergedError as err:
        # one start that cannot run does not end the others
        summary.update(error=str(err), objective_mm=None, objective_sharp_mm=None)
        return None, None, summary
    conf = None
    if verify and kind.scores_masks:  # its mask, in its folder, as the run's is scored
        conf = scored_or_error(kind, sub, res.phi, "optimized")
    elif verify:
        conf = conforming_or_error(kind, res.phi, f"start {i}")
    summary.update(
        iterations=res.iterations,
        converged=res.converged,
        reason=res.reason,
        objective_mm=rec["objective_mm"],
        objective_sharp_mm=None if conf is None else conf.get("objective_mm"),
        area_fraction=rec["area_fraction"],
    )
    if conf is not None and "error" in conf:
        summary["conforming_error"] = conf["error"]
    if comm.rank == 0 and not quiet:
        print(
            f"start {i} ({label}): smoothed {mm_text(summary['objective_mm'])}, sharp "
            f"{mm_text(summary['objective_sharp_mm'])}, {res.iterations} iterations "
            f"({res.reason})",
            flush=True,
        )
    return res, conf, summary


def _multi_start(
    kind: RunKind, out: Path, count: int, args: tuple, verify: bool
) -> tuple[OptimizationResult, dict | None, list[dict], int]:
    """Optimise from ``count`` initial designs (``start_designs``) and keep the best.

    Each start has its checkpoint and design files in ``out/starts/<i>``; the best is the
    largest sharp objective (conforming mesh), or the largest smoothed one without
    ``verify`` or when no conforming solve succeeded. ``args``: ``resume``, ``max_iter``,
    ``quiet`` and ``callback`` of each start's ``_optimise``.

    Returns:
        The best result, its conforming-solve dict (None without ``verify``), the per-start
        summaries and the index of the best start.
    """
    designs = start_designs(kind.cfg, kind.problem, count)
    if len(designs) < count and kind.comm.rank == 0:
        import logging

        logging.getLogger(__name__).warning(
            "only %d initial designs pass the configuration checks (%d starts asked)",
            len(designs),
            count,
        )
    runs: list = []
    for i, start in enumerate(designs):
        runs.append(_run_start(kind, out, i, start, args, verify, runs))
    results, sharps, summaries = (list(column) for column in zip(*runs, strict=True))
    ok = [i for i, r in enumerate(results) if r is not None]
    if not ok:
        raise SolverDivergedError(
            kind.cfg.voltage, kind.cfg.voltage, f"none of the {len(designs)} starts could run", 0
        )
    best = best_start(summaries, ok)
    result = results[best]
    assert result is not None
    kind.write_design(out, result)
    return result, sharps[best], summaries, best


def optimize_case(
    cfg: Config,
    out: Path,
    resume: bool = False,
    max_iter: int | None = None,
    quiet: bool = False,
    comm: MPI.Comm = MPI.COMM_WORLD,
    verify: bool = True,
    pictures: bool = True,
    callback: Callable[[dict, MembraneState, np.ndarray], None] | None = None,
    log: bool = False,
) -> dict:
    """Optimise ``cfg``'s electrode (or electrodes), compare with the intuitive designs,
    verify, write files.

    ``verify`` solves the optimised, the intuitive and the same-area intuitive design with a
    sharp electrode on a conforming mesh (``verify.conforming_solve``) and bases
    ``improvement_percent`` on those sharp objectives; ``pictures`` produces the pictures,
    field maps, animation and masks (``dea-fenicsx report`` can do it later). With
    ``optimization.starts`` = K > 1 the optimisation runs from K initial designs
    (``start_designs``, checkpoints in ``out/starts/<i>``) and the best sharp one is kept.
    ``callback(row, state, phi)`` is called after every accepted iteration with its history
    row, the solved ``MembraneState`` and the design. ``log`` also appends the log to
    ``out/run.log`` (the command line's).

    Returns:
        The ``result.json`` content: the ``solve`` record of the optimised design plus
        ``objective_sharp_mm``, ``intuitive`` and ``intuitive_same_area`` (smoothed records
        with their ``objective_sharp_mm`` and ``conforming`` dicts), ``improvement_percent``
        (sharp with ``verify``, else smoothed: ``improvement_basis``),
        ``improvement_smoothed_percent``, ``improvement_same_area_percent``, ``iterations``,
        ``converged``, ``reason``, ``area_constraint``, ``conforming`` (the optimised
        design's sharp solve) and, with K > 1, ``starts`` and ``best_start``. With several
        electrodes every load case's records and improvements, no same-area design
        (``app.designs``).

    The run folder is locked for the call (``runlock``). SIGINT or SIGTERM (``interrupt``)
    ends the optimisation before its next iteration with the checkpoint, ``history.csv``,
    the best design so far and a ``result.json`` with ``"reason": "interrupted"``; then
    ``interrupt.Interrupted`` is raised (its message says how to resume).

    Raises:
        runlock.RunFolderBusy: another process writes to ``out``.
        interrupt.Interrupted: after SIGINT or SIGTERM, the files written.
    """
    out = Path(out)
    cfg = petsc_files.placed(cfg, out)  # the config's PETSc files in the run folder
    with runlock.hold(out, comm), interrupt.catch():
        if log:
            from dea_fenicsx.base import logs

            logs.log_to(out, comm)
        return _optimize_case(cfg, out, (resume, max_iter, quiet, callback), comm, verify, pictures)


def _optimize_case(
    cfg: Config, out: Path, args: tuple, comm: MPI.Comm, verify: bool, pictures: bool
) -> dict:
    """``optimize_case`` with the folder locked and the signals caught; ``args``:
    ``resume``, ``max_iter``, ``quiet`` and ``callback``."""
    if comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        for stale in out.glob(".*.tmp"):  # left by a writer killed mid-write; never read
            stale.unlink(missing_ok=True)
        (out / FAILURE_JSON).unlink(missing_ok=True)
    t0 = time.perf_counter()
    kind = kind_of(cfg)(Problem.build(cfg, comm))
    kind.start(out)
    count = int(cfg.optimization["starts"])
    starts = conf = None
    if count > 1:
        result, conf, starts, best = _multi_start(kind, out, count, args, verify)
    else:
        resume, max_iter, quiet, callback = args
        result = _optimise(kind, out, resume, max_iter, quiet, callback=callback)
    if result.reason == "interrupted" or interrupt.requested(comm):
        raise _interrupted(kind, out, result)
    record, designs = _final_records(kind, out, result)
    if verify:
        _verify(kind, out, record, designs, result, conf)
    kind.compare(record, designs[0][1])
    if starts is not None:
        record.update(starts=starts, best_start=best)
    if interrupt.requested(comm):  # during the final solves or the verification
        raise _interrupted(kind, out, result)
    record["total_wall_s"] = time.perf_counter() - t0
    _write_record(kind, out, record, quiet=args[2], starts=starts is not None)
    if pictures:
        _pictures(kind, out, record, result.phi, designs[0][2])
    return record


def _final_records(
    kind: RunKind, out: Path, result: OptimizationResult
) -> tuple[dict, list[tuple[str, dict, np.ndarray]]]:
    """The records of the optimised design and its comparisons (the intuitive design and,
    where it applies, the same-area one) on fresh solves (cold start: no dependence on the
    path taken): the optimised design's record and ``(name, record, design)`` of each
    comparison whose solve succeeded."""
    problem = kind.problem
    saved = f"the design is saved in {out / kind.design_file}"
    intuitive_phi = kind.intuitive()
    try:
        intuitive = kind.cold_record(intuitive_phi, "intuitive")
    except SolverDivergedError as err:
        stage = f"final solve of the intuitive design; {saved}"
        raise save_failure(problem, out, err, stage) from None
    designs = [("intuitive", intuitive, intuitive_phi)]
    same = None
    try:
        same_phi = kind.same_area()
    except ValueError as err:
        same_phi, same = None, {"error": str(err)}
    if same_phi is not None:
        try:
            same = kind.cold_record(same_phi, "intuitive (same area)")
            designs.append(("intuitive (same area)", same, same_phi))
        except SolverDivergedError as err:
            same = {"error": f"smoothed solve failed: {err}"}
    try:
        record = kind.cold_record(result.phi, "optimized")
    except SolverDivergedError as err:
        stage = f"final solve of the optimized design; {saved}"
        raise save_failure(problem, out, err, stage) from None
    smoothed = improvement(record["objective_mm"], intuitive["objective_mm"])
    record.update(intuitive=intuitive)
    if same is not None:
        record["intuitive_same_area"] = same
    record.update(improvement_percent=smoothed, improvement_smoothed_percent=smoothed)
    if same is not None:
        record["improvement_same_area_percent"] = improvement(
            record["objective_mm"], same.get("objective_mm")
        )
    record.update(
        improvement_basis="smoothed",
        iterations=result.iterations,
        converged=result.converged,
        reason=result.reason,
        rejected_steps=result.rejected,
        best_iteration=result.best_iteration,
        **kind.targets(),
    )
    if result.levels:
        record["levels"] = result.levels
    return record, designs


def _verify(
    kind: RunKind,
    out: Path,
    record: dict,
    designs: list[tuple[str, dict, np.ndarray]],
    result: OptimizationResult,
    conf: dict | None,
) -> None:
    """The sharp electrodes of the optimised design and of the comparisons on conforming
    meshes, and the improvements of the sharp objectives. Where ``kind.scores_masks``
    (any membrane, one electrode or several): each design's mask as written
    (``mask.dxf``, ...) is read back and solved, with its ``mask_check``; the optimised
    level sets' own contours stay beside it as ``conforming_levelset``. Time designs: the
    contours' marches (``conf`` if a start solved them)."""
    checks = []
    if kind.scores_masks:
        checks += [("optimized", CONTOUR, kind.conforming(result.phi))]
        checks += [("optimized", MASK, kind.score(out, result.phi, "optimized"))]
    elif conf is None:
        checks += [("optimized", CONTOUR, kind.conforming(result.phi))]
    for name, _, phi in designs:
        if kind.scores_masks:
            checks.append((name, MASK, kind.score(out, phi, name)))
        else:
            checks.append((name, CONTOUR, kind.conforming(phi)))
    # the meshes side by side, each on its own rank: a run's four checks take the gmsh
    # time of two on two ranks
    sharp = iter(sharp_or_errors(kind, checks))
    if kind.scores_masks:
        contour = next(sharp)
        record["conforming_levelset"] = contour
        record["objective_levelset_sharp_mm"] = contour.get("objective_mm")
        conf = _mask_check_moved(next(sharp), record)
    elif conf is None:
        conf = next(sharp)
    if "objective_mm" in conf:
        conf["difference_percent"] = improvement(conf["objective_mm"], record["objective_mm"])
    record["conforming"] = conf
    record["objective_sharp_mm"] = conf.get("objective_mm")
    for _, rec, _ in designs:
        rec["conforming"] = (
            _mask_check_moved(next(sharp), rec) if kind.scores_masks else next(sharp)
        )
        rec["objective_sharp_mm"] = rec["conforming"].get("objective_mm")
    s_opt, s_int = record["objective_sharp_mm"], designs[0][1]["objective_sharp_mm"]
    record.update(improvement_percent=improvement(s_opt, s_int), improvement_basis="sharp")
    if "intuitive_same_area" in record:
        s_same = record["intuitive_same_area"].get("objective_sharp_mm")
        record["improvement_same_area_percent"] = improvement(s_opt, s_same)
    compared = [("optimized", record), ("intuitive", designs[0][1])]
    if "intuitive_same_area" in record:
        compared.append(("same area", record["intuitive_same_area"]))
    missing = [name for name, rec in compared if rec.get("objective_sharp_mm") is None]
    if missing:
        record["improvement_error"] = (
            "no sharp objective of the " + ", ".join(missing) + " design (conforming "
            "solve failed, see its 'conforming' entry); the smoothed comparison is in "
            "improvement_smoothed_percent"
        )


def _mask_check_moved(scored: dict, rec: dict) -> dict:
    """The solve of a design's mask (``kind.score``) with its ``mask_check`` moved to
    ``rec``."""
    if "mask_check" in scored:
        rec["mask_check"] = scored.pop("mask_check")
    return scored


def _write_record(kind: RunKind, out: Path, record: dict, quiet: bool, starts: bool) -> None:
    """``result.json`` (non-finite values listed and nulled, in place) and the summary."""
    bad: list[str] = []
    record.update(finite(record, bad=bad))
    if bad:
        record["non_finite"] = bad
    if kind.comm.rank == 0:
        checkpoint.write_json(out / "result.json", record)
        if not quiet:
            print(kind.summary(record), flush=True)
            files = f"history.csv {kind.design_file} result.json"
            files += " starts/*/checkpoint.npz" if starts else " checkpoint.npz"
            print(f"files in {out}/: {files}")


def _pictures(
    kind: RunKind, out: Path, record: dict, phi: np.ndarray, intuitive_phi: np.ndarray
) -> None:
    """The pictures, field maps, animation and masks; what they add to the record is
    written to ``result.json`` too. Collective; rank 0 writes."""
    added = kind.pictures(out, phi, intuitive_phi)
    if added:
        record.update(added)
        if kind.comm.rank == 0:
            checkpoint.write_json(out / "result.json", finite(record))
    signum = interrupt.requested(kind.comm)
    if signum:
        raise interrupt.Interrupted(
            signum,
            f"interrupted by {signal.Signals(signum).name} while drawing the pictures; "
            f"the result in {out} is complete; draw them with: dea-fenicsx report {out}",
        )
