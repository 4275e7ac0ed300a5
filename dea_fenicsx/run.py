"""One optimisation run of a case, with its files: the ``optimize`` subcommand's work.

Writes to the run folder (rank 0, atomically): ``history.csv``, ``levelset.npz``,
``result.json`` and, during the run, ``checkpoint.npz`` (and ``snapshots.npz`` for the
animation). The design files are written as soon as the optimisation loop ends, before the
final solves and the verification. If a state solve diverges where the run cannot go on,
the last converged state is written (``last_converged.xdmf``, ``failure.json``) and the
error names them. No NaN or Inf reaches a result file.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from dea_fenicsx import checkpoint, levelset
from dea_fenicsx.analysis import Problem
from dea_fenicsx.config import Config
from dea_fenicsx.optimize import OptimizationResult, Optimizer, history_csv
from dea_fenicsx.state import SolverDivergedError
from dea_fenicsx.verify import conforming_solve


def _progress(comm: MPI.Comm, total: int, quiet: bool):
    """A tqdm bar on rank 0 (None elsewhere or when quiet)."""
    if quiet or comm.rank != 0:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="it", dynamic_ncols=True, desc="optimize")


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
    from dea_fenicsx import post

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


def _percent(value: float | None) -> str:
    return "n/a" if value is None else f"{value:+.2f} %"


def optimize_case(
    cfg: Config,
    out: Path,
    resume: bool = False,
    max_iter: int | None = None,
    quiet: bool = False,
    comm: MPI.Comm = MPI.COMM_WORLD,
    verify: bool = True,
    pictures: bool = True,
) -> dict:
    """Optimise ``cfg``'s electrode, compare with the intuitive design, verify, write files.

    ``verify`` re-solves the final design on a conforming mesh; ``pictures`` produces the
    pictures, field maps, animation and masks (``dea-fenicsx report`` can do it later).

    Returns:
        The ``result.json`` content: the ``solve`` record of the optimised design plus
        ``intuitive``, ``improvement_percent``, ``iterations``, ``converged``, ``reason``
        and ``conforming`` (the sharp-electrode check on a conforming mesh).
    """
    out = Path(out)
    if comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        for stale in out.glob(".*.tmp"):  # left by a writer killed mid-write; never read
            stale.unlink(missing_ok=True)
        (out / FAILURE_JSON).unlink(missing_ok=True)
    t0 = time.perf_counter()
    problem = Problem.build(cfg, comm)
    optimizer = Optimizer(problem)
    total = cfg.optimization["max_iter"] if max_iter is None else max_iter
    bar = _progress(comm, total, quiet)

    def show(row: dict) -> None:
        if bar is not None:
            bar.update(1)
            bar.set_postfix(
                J=f"{row['objective_mm']:.4f} mm",
                f=f"{row['area_fraction']:.3f}",
                s=f"{row['step_s']:.2f}",
            )

    try:
        result: OptimizationResult = optimizer.run(
            out=out, resume=resume, max_iter=max_iter, callback=show
        )
    except SolverDivergedError as err:
        raise save_failure(problem, out, err, "the optimisation cannot start") from None
    finally:
        if bar is not None:
            bar.close()
    # the design is safe before anything else can fail
    rows = [list(r.values()) for r in result.history]
    if not np.all(np.isfinite(np.array(rows, dtype=float))):
        raise ValueError("non-finite value in the optimisation history")  # never: rejected
    if comm.rank == 0:
        checkpoint.write_text(out / "history.csv", history_csv(result.history))
        levelset.save_npz(out / "levelset.npz", result.grid, result.phi)
        checkpoint.write_npz(out / "snapshots.npz", phi=np.array(result.snapshots))

    # final records on fresh solves (cold start: no dependence on the path taken)
    saved = f"the design is saved in {out / 'levelset.npz'}"
    t1 = time.perf_counter()
    try:
        info = problem.solve(problem.intuitive(), warm=False)
    except SolverDivergedError as err:
        raise save_failure(
            problem, out, err, f"final solve of the intuitive design; {saved}"
        ) from None
    intuitive = problem.record(problem.intuitive(), "intuitive", info, time.perf_counter() - t1)
    t1 = time.perf_counter()
    try:
        info = problem.solve(result.phi, warm=False)
    except SolverDivergedError as err:
        raise save_failure(
            problem, out, err, f"final solve of the optimized design; {saved}"
        ) from None
    record = problem.record(result.phi, "optimized", info, time.perf_counter() - t1)
    j_int, j_opt = intuitive["objective_mm"], record["objective_mm"]
    record.update(
        intuitive=intuitive,
        improvement_percent=100 * (j_opt - j_int) / abs(j_int) if j_int else None,
        iterations=result.iterations,
        converged=result.converged,
        reason=result.reason,
        rejected_steps=result.rejected,
        best_iteration=result.best_iteration,
        area_fraction_target=cfg.area_fraction,
        total_wall_s=time.perf_counter() - t0,
    )
    if verify:
        try:
            conf = conforming_solve(cfg, result.grid, result.phi, comm=comm)
            diff = conf["objective_mm"] - j_opt
            conf["difference_percent"] = 100 * diff / abs(j_opt) if j_opt else None
        except (SolverDivergedError, RuntimeError) as err:
            # gmsh can fail on a raw, early design (a contour that self-touches): the check
            # is then reported as missing, the optimisation result stands
            conf = {"error": f"conforming-mesh check failed: {err}"}
        record["conforming"] = conf
    bad: list[str] = []
    record = finite(record, bad=bad)
    if bad:
        record["non_finite"] = bad
    if comm.rank == 0:
        checkpoint.write_json(out / "result.json", record)
        if not quiet:
            conforming = record.get("conforming", {}).get("objective_mm")
            print(
                f"{cfg.name}: intuitive {j_int:.4f} mm, optimized {j_opt:.4f} mm "
                f"({_percent(record['improvement_percent'])}), area fraction "
                f"{record['area_fraction']:.4f} (target {cfg.area_fraction}), "
                f"{result.iterations} iterations ({result.reason})"
                + (f"; conforming mesh {conforming:.4f} mm" if conforming is not None else "")
            )
            print(f"files in {out}/: history.csv levelset.npz result.json checkpoint.npz")
    if pictures:
        # pictures, field maps + XDMF, animation and masks (collective; rank 0 writes)
        from dea_fenicsx.report import produce

        comm.barrier()
        produce(problem, out, phi=result.phi)
    return record
