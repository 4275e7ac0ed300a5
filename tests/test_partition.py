"""Two ``mpirun -n 2`` runs partition a mesh the same way.

PT-Scotch, DOLFINx's partitioner, partitions with several threads by default, and then
not the same way twice (rank 0 held 528, 531 or 534 of the small Case I's dofs, and two
runs of one optimisation parted by 1e-15 from the first iteration). Importing
``dea_fenicsx`` sets it to one thread (``SCOTCH_PTHREAD_NUMBER``, unless the environment
sets it); the runs here start without the variable, so that the package's setting is
what is tested.
"""

from __future__ import annotations

import os
import subprocess
import sys

SCRIPT = """
import hashlib
import dea_fenicsx  # noqa: F401 - the partitioner's threads
import dolfinx.mesh
from mpi4py import MPI
comm = MPI.COMM_WORLD
mesh = dolfinx.mesh.create_rectangle(
    comm, [[0.0, 0.0], [1.0, 1.0]], [40, 40], diagonal=dolfinx.mesh.DiagonalType.crossed
)
mine = (mesh.topology.index_map(2).size_local, hashlib.md5(mesh.geometry.x.tobytes()).hexdigest())
every = comm.gather(mine, root=0)
if comm.rank == 0:
    print(every)
"""


def test_two_runs_partition_the_mesh_alike():
    env = {k: v for k, v in os.environ.items() if k != "SCOTCH_PTHREAD_NUMBER"}
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    env["OMPI_MCA_rmaps_base_oversubscribe"] = "1"
    cmd = ["mpirun", "-n", "2", sys.executable, "-c", SCRIPT]
    runs = [
        subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300) for _ in range(3)
    ]
    for run in runs:
        assert run.returncode == 0, run.stderr
    partitions = [run.stdout.strip() for run in runs]
    assert partitions[0] and partitions[0] == partitions[1] == partitions[2], partitions
