# %% [markdown]
# # Mesh convergence on a circular membrane against the axisymmetric solution
#
# A disk of radius $B = 20$ mm, prestretched 3 x 3 and clamped on its edge, carries a
# concentric disk electrode of radius $A = 10$ mm at 6 kV. By symmetry the state is
# axisymmetric: with $\lambda_1 = dr/dR$, $\lambda_2 = r/R$ and the plane-stress condition
# $s_3 = 0$, radial equilibrium is the ODE
#
# $$\frac{d(R\,s_1)}{dR} = s_2, \qquad r(B) = \lambda_p B,\quad \lambda_1 = \lambda_2
# \text{ at the centre},$$
#
# ($s_i = \partial W/\partial\lambda_i$, the same energy as the FE forms), solved to
# $10^{-8}$ by `scipy.integrate.solve_bvp` in `tests/axisymmetric.py`, independently of the
# FE code. The FE state on gmsh meshes of the disk (the electrode's edge embedded, a sharp
# electrode) gives the radial displacement at seven radii; its largest relative error in the
# voltage-induced part, for P1 and P2 and element sizes $h$, and the observed rates
# $p = \log_2(e(h)/e(h/2))$. The circle's edge is meshed by straight segments, so P2 too is
# limited by the geometry at second order.
#
# Run: `python demos/circle_convergence.py` (or under `mpirun -n 2`; `--small` for a quick
# check). Output: `demos/output/circle_convergence/` (`convergence.csv`, `convergence.png`,
# `summary.json`).

# %%
import sys
from pathlib import Path

try:
    here = Path(__file__).resolve().parent
except NameError:  # in a notebook: run from the demos folder
    here = Path.cwd()
sys.path.insert(0, str(here))
sys.path.insert(0, str(here.parent / "tests"))  # the independent reference of the tests
import _common  # noqa: E402  (imports dea_fenicsx first: VTK/DOLFINx load order)
import dolfinx.mesh  # noqa: E402
import numpy as np  # noqa: E402
from axisymmetric import Model, solve  # noqa: E402

from dea_fenicsx import config, geometry  # noqa: E402
from dea_fenicsx.meshes import OutlineMeshParams, outline_membrane  # noqa: E402
from dea_fenicsx.state import MembraneState  # noqa: E402

args = _common.parse(
    _common.parser("Mesh convergence on a circle against the ODE"), "circle_convergence"
)
say = _common.say
B, A = 0.02, 0.01
RADII = np.array([2.5, 5.0, 7.5, 10.0, 12.5, 15.0, 17.5]) * 1e-3
ANGLES = np.linspace(0.3, 2.5, len(RADII))
POINTS = np.c_[RADII * np.cos(ANGLES), RADII * np.sin(ANGLES)]
SIZES = [2e-3, 1e-3] if args.small else [2e-3, 1e-3, 5e-4, 2.5e-4]
DEGREES = [1] if args.small else [1, 2]


def induced(size: float, degree: int):
    """The FE voltage-induced radial displacement at POINTS (m) and the config."""
    targets = [{"point_mm": (p * 1e3).tolist(), "direction": [1.0, 0.0]} for p in POINTS]
    cfg = config.from_dict({"name": "circle", "mesh": {"degree": degree}, "targets": targets})
    params = OutlineMeshParams(
        geometry.circle(B), size, degree=degree, embedded=(geometry.Ring(radius=A),)
    )
    data = outline_membrane(_common.COMM, params)
    data.names["frame"] = data.names["outer"]  # the clamped part, as the solver names it
    state = MembraneState(cfg, data, electrode="cells")
    cells = data.mesh.topology.index_map(2)
    ids = np.arange(cells.size_local + cells.num_ghosts, dtype=np.int32)
    mid = dolfinx.mesh.compute_midpoints(data.mesh, 2, ids)
    state.set_design_values((np.hypot(mid[:, 0], mid[:, 1]) < A).astype(float))
    state.solve()
    return np.sum(state.target_displacements() * POINTS, axis=1) / RADII, cfg, state.ndofs()


# %% [markdown]
# ## Errors and rates

# %%
reference = None
rows = []
for degree in DEGREES:
    errors = []
    for size in SIZES:
        fe, cfg, dofs = induced(size, degree)
        if reference is None:
            c = cfg.constants
            model = Model(c["mu"], c["kappa"], cfg.permittivity, cfg.thickness)
            u = solve(model, B, cfg.prestretch, cfg.voltage, A).radial_displacement(RADII)
            reference = u - (cfg.prestretch - 1) * RADII
        err = float(np.max(np.abs(fe - reference) / np.abs(reference)))
        rate = float(np.log2(errors[-1] / err)) if errors else None
        errors.append(err)
        rows.append(
            {"degree": degree, "h_mm": size * 1e3, "dofs": dofs, "error": err, "rate": rate}
        )
        say(f"P{degree}, h = {size * 1e3:5.2f} mm, {dofs:7d} dofs: error {err:.3e}, rate {rate}")
_common.write_csv(args.out / "convergence.csv", rows)
_common.write_json(args.out / "summary.json", {"rows": rows})

# %%
if _common.COMM.rank == 0:
    plt = _common.pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4), layout="constrained")
    for degree in DEGREES:
        mine = [r for r in rows if r["degree"] == degree]
        ax.loglog([r["h_mm"] for r in mine], [r["error"] for r in mine], "o-", label=f"P{degree}")
    h = np.array(SIZES) * 1e3
    ax.loglog(h, rows[0]["error"] * (h / h[0]) ** 2, "k:", lw=1, label="slope 2")
    ax.set_xlabel("element size h (mm)")
    ax.set_ylabel("largest relative error of the induced u_r")
    ax.set_title("circle, concentric disk electrode, 6 kV")
    ax.legend()
    fig.savefig(args.out / "convergence.png", dpi=110)
