"""One optimisation run of a case, with its files: the ``optimize`` subcommand's work.

Writes to the run folder (rank 0, atomically): ``history.csv``, ``levelset.npz``,
``result.json`` and, during the run, ``checkpoint.npz`` (and ``snapshots.npz`` for the
animation).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from dea_fenicsx import checkpoint, levelset
from dea_fenicsx.analysis import Problem
from dea_fenicsx.config import Config
from dea_fenicsx.optimize import OptimizationResult, Optimizer, history_csv
from dea_fenicsx.verify import conforming_solve


def _progress(comm: MPI.Comm, total: int, quiet: bool):
    """A tqdm bar on rank 0 (None elsewhere or when quiet)."""
    if quiet or comm.rank != 0:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="it", dynamic_ncols=True, desc="optimize")


def optimize_case(
    cfg: Config,
    out: Path,
    resume: bool = False,
    max_iter: int | None = None,
    quiet: bool = False,
    comm: MPI.Comm = MPI.COMM_WORLD,
    verify: bool = True,
) -> dict:
    """Optimise ``cfg``'s electrode, compare with the intuitive design, verify, write files.

    Returns:
        The ``result.json`` content: the ``solve`` record of the optimised design plus
        ``intuitive``, ``improvement_percent``, ``iterations``, ``converged``, ``reason``
        and ``conforming`` (the sharp-electrode check on a conforming mesh).
    """
    out = Path(out)
    if comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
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

    result: OptimizationResult = optimizer.run(
        out=out, resume=resume, max_iter=max_iter, callback=show
    )
    if bar is not None:
        bar.close()

    # final records on fresh solves (cold start: no dependence on the path taken)
    t1 = time.perf_counter()
    info = problem.solve(problem.intuitive(), warm=False)
    intuitive = problem.record(problem.intuitive(), "intuitive", info, time.perf_counter() - t1)
    t1 = time.perf_counter()
    info = problem.solve(result.phi, warm=False)
    record = problem.record(result.phi, "optimized", info, time.perf_counter() - t1)
    j_int, j_opt = intuitive["objective_mm"], record["objective_mm"]
    record.update(
        intuitive=intuitive,
        improvement_percent=100 * (j_opt - j_int) / abs(j_int) if j_int else None,
        iterations=result.iterations,
        converged=result.converged,
        reason=result.reason,
        area_fraction_target=cfg.area_fraction,
        total_wall_s=time.perf_counter() - t0,
    )
    if verify:
        conf = conforming_solve(cfg, result.grid, result.phi, comm=comm)
        conf["difference_percent"] = 100 * (conf["objective_mm"] - j_opt) / abs(j_opt)
        record["conforming"] = conf
    if comm.rank == 0:
        checkpoint.write_text(out / "history.csv", history_csv(result.history))
        levelset.save_npz(out / "levelset.npz", result.grid, result.phi)
        checkpoint.write_npz(out / "snapshots.npz", phi=np.array(result.snapshots))
        checkpoint.write_json(out / "result.json", record)
        if not quiet:
            conforming = record.get("conforming", {}).get("objective_mm")
            print(
                f"{cfg.name}: intuitive {j_int:.4f} mm, optimized {j_opt:.4f} mm "
                f"({record['improvement_percent']:+.2f} %), area fraction "
                f"{record['area_fraction']:.4f} (target {cfg.area_fraction}), "
                f"{result.iterations} iterations ({result.reason})"
                + (f"; conforming mesh {conforming:.4f} mm" if conforming is not None else "")
            )
            print(f"files in {out}/: history.csv levelset.npz result.json checkpoint.npz")
    return record
