"""``bench --time-steps N ...``: the cost of a design's time response and its gradient.

Case I's membrane with the viscoelastic preset (``vhb4910-wang2016``, 4 kV step: its
equilibrium exists), the intuitive design marched to 1 s in N steps (the forward march of a
``[time]`` objective) and its discrete adjoint backward in time, beside today's
optimisation iteration of the hyperelastic Case I on the same mesh (``bench.bench_mesh``):
how a time design's iteration compares, and how it grows with N. Also the memory the
forward states take (``Snapshots``: one displacement and internal-variable set per step).
"""

from __future__ import annotations

import tempfile
import time
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
from mpi4py import MPI

#: The time of the benchmark's objective (s) and the voltage of its step (kV).
END_S = 1.0
STEP_KV = 4.0


def timed_case(n: int, steps: int):
    """Case I with the preset, designed for the displacement at ``END_S`` in ``steps``."""
    from dea_fenicsx import config

    raw = tomllib.loads(resources.files("dea_fenicsx.cases").joinpath("case1.toml").read_text())
    raw["material"] = {"preset": "vhb4910-wang2016"}
    raw["loading"]["voltage_kV"] = STEP_KV
    raw["mesh"] = {**raw.get("mesh", {}), "n": n}
    raw["time"] = {"history": f"step:{STEP_KV:g}", "time_s": END_S, "dt_s": END_S / steps}
    return config.from_dict(raw)


def _snapshot_bytes(snapshots, comm: MPI.Comm) -> int:
    """The bytes of the stored forward states over all ranks."""
    local = sum(step[1].nbytes + sum(q.nbytes for q in step[2]) for step in snapshots.steps)
    return comm.allreduce(local, op=MPI.SUM)


def bench_steps(n: int, steps: int, repeats: int, comm: MPI.Comm) -> dict:
    """Median wall times (slowest rank) of the march and its adjoint in ``steps`` steps."""
    from dea_fenicsx.optim.analysis import Problem
    from dea_fenicsx.optim.timeobjective import TimeResponseObjective

    problem = Problem.build(timed_case(n, steps), comm)
    objective = TimeResponseObjective(problem)
    phi = problem.intuitive()
    forward, backward = [], []
    for k in range(repeats + 1):  # the first compiles the adjoint's forms: untimed
        t0 = time.perf_counter()
        objective.march(phi, keep=True)
        t1 = time.perf_counter()
        objective.gradient()
        t2 = time.perf_counter()
        if k:
            forward.append(comm.allreduce(t1 - t0, op=MPI.MAX))
            backward.append(comm.allreduce(t2 - t1, op=MPI.MAX))
    response = objective.response
    fwd, adj = float(np.median(forward)), float(np.median(backward))
    return {
        "steps": steps,
        "forward_s": fwd,
        "adjoint_s": adj,
        "forward_adjoint_s": fwd + adj,
        "per_step_s": (fwd + adj) / steps,
        "fixed_point_iterations_mean": float(np.mean(response.iterations[1:])),
        "snes_iterations": int(sum(response.snes_iterations)),
        "snapshot_mib": _snapshot_bytes(objective._snapshots, comm) / 2**20,
    }


def run(n: int, steps: list[int], repeats: int = 3, comm: MPI.Comm = MPI.COMM_WORLD) -> dict:
    """The JSON record: the hyperelastic iteration of Case I and each step count's history."""
    from dea_fenicsx.app.bench import bench_mesh

    with tempfile.TemporaryDirectory(prefix="dea-bench-") as tmp:
        workdir = Path(comm.bcast(tmp if comm.rank == 0 else None, root=0))
        iteration = bench_mesh("case1", n, 5, 2, None, comm, workdir)
        comm.barrier()
    rows = [bench_steps(n, k, repeats, comm) for k in steps]
    for row in rows:
        row["per_hyperelastic_iteration"] = row["forward_adjoint_s"] / iteration["median_s"]
    return {
        "benchmark": "time history (forward + adjoint)",
        "case": f"case1, vhb4910-wang2016, {STEP_KV:g} kV step, objective at {END_S:g} s",
        "mpi_size": comm.size,
        "mesh_n": n,
        "repeats": repeats,
        "hyperelastic_iteration_s": iteration["median_s"],
        "histories": rows,
    }


def main(args) -> int:
    """``bench --time-steps``: print (and with ``--json``, write) the record of ``run``."""
    from dea_fenicsx.config import ConfigError

    comm = MPI.COMM_WORLD
    from dea_fenicsx.config.history import MAX_TIME_STEPS

    bad = [k for k in args.time_steps if not 1 <= k <= MAX_TIME_STEPS]
    if bad:
        raise ConfigError(
            f"--time-steps {bad[0]}: each must be an integer in [1, {MAX_TIME_STEPS:g}]"
        )
    from dea_fenicsx.app.bench import emit

    emit(run(args.mesh[0], list(args.time_steps), comm=comm), args.json, comm)
    return 0
