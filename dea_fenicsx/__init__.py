"""dea-fenicsx: electrode design of dielectric elastomer actuators by level-set optimisation.

The Python API (``dea_fenicsx.app.api``), imported on first use so that ``import
dea_fenicsx`` stays light::

    from dea_fenicsx import load_config, optimize
    cfg = load_config("case1", overrides={"mesh.n": 30, "optimization.max_iter": 50})
    result = optimize(cfg, out="runs/case1", callback=lambda row, state, phi: ...)
    print(result.improvement_percent)

Layers (each package's ``__init__`` says what it may import): ``app`` -> ``optim`` ->
``cases`` -> ``state``, ``levelset`` -> ``linalg`` -> ``config`` -> ``base``, ``forms``,
``meshes``.
"""

import os

# PT-Scotch, DOLFINx's mesh partitioner, partitions with several threads by default, and
# then not the same way twice: two `mpirun -n 2` runs of one config gave each rank other
# cells (528, 531, 534 of the small Case I's dofs on rank 0) and parted by 1e-15 from the
# first iteration. With one thread it partitions the same way every run.
os.environ.setdefault("SCOTCH_PTHREAD_NUMBER", "1")

# VTK's PyPI wheels are built with the pre-C++11 libstdc++ string ABI. If DOLFINx's libraries
# load first, their std::regex instantiations interpose VTK's and pyvista aborts in
# std::bad_alloc when it formats text; loading VTK's core first keeps its own.
try:
    import vtkmodules.vtkCommonCore  # noqa: F401
except ImportError:  # rendering is optional
    pass

__version__ = "0.1.0"

#: The public API, from ``dea_fenicsx.app.api``.
API = ("load_config", "solve", "optimize", "OptimizeResult")
__all__ = [*API, "__version__"]


def __getattr__(name: str):
    """``from dea_fenicsx import optimize`` and the rest of the API, imported lazily."""
    if name in API:
        from dea_fenicsx.app import api

        return getattr(api, name)
    raise AttributeError(f"module 'dea_fenicsx' has no attribute {name!r}")
