# %% [markdown]
# # A pure-shear actuator: push a free edge outwards
#
# The classical pure-shear set-up of dielectric elastomers: a wide strip, $W \times H_0 =
# 120 \times 20$ mm in the reference configuration, 1 mm thick, clamped along its long
# edges (top and bottom) and free on its short ones (`clamped = ["top", "bottom"]`),
# prestretched by the clamps only across them, $(\lambda_x, \lambda_y) = (1, 3)$
# (`prestretch = [1.0, 3.0]`): 120 x 60 mm once mounted. We look for the electrode (6 kV)
# that moves the middle of the right free edge, $P = (W/2, 0)$, outwards:
#
# $$\min_\Omega J = -e_x \cdot \big(u_P(\Phi) - u_P(0)\big), \qquad |\Omega| = f\,|D|.$$
#
# ## Pure shear, in closed form
#
# Far from the free edges nothing depends on $X$: the clamps, which cannot shorten, hold
# $\lambda_x$, and equilibrium $\partial s_y/\partial Y = 0$ makes $\lambda_y$ uniform, the
# frame's. Only the thickness stretch $\lambda_3$ is free. With the Gibbs energy density of
# the model (compressible neo-Hookean, an electrode $\chi = 1$ at the nominal field
# $E = \Phi / H$),
#
# $$W(\lambda_x, \lambda_y, \lambda_3) = \frac{\mu}{2}\big(\bar I_1 - 3\big)
#   + \frac{\kappa}{2}(J - 1)^2 - \chi\,\frac{\varepsilon}{2}
#   \frac{\lambda_x \lambda_y}{\lambda_3} E^2, \qquad
#   J = \lambda_x \lambda_y \lambda_3, \quad
#   \bar I_1 = J^{-2/3}(\lambda_x^2 + \lambda_y^2 + \lambda_3^2),$$
#
# plane stress $s_3 = \partial W / \partial \lambda_3 = 0$ is one equation for
# $\lambda_3$ at each voltage, and the nominal stresses follow,
#
# $$s_x = \frac{\partial W}{\partial \lambda_x}, \qquad
#   s_y = \frac{\partial W}{\partial \lambda_y}.$$
#
# $s_x \neq 0$: the clamps pull along themselves (in uniaxial tension the strip would
# contract, $\lambda_x < 1$). Near the free edges the state is not homogeneous: there
# $s_x = 0$ and the strip necks inwards. The prestretched state is therefore *solved*
# (the frame imposes $x = \mathrm{diag}(\lambda_x, \lambda_y) X$ on the clamped edges
# only), and the targets, the pictures and the gaps between electrodes use that solved
# state. The first part checks the strip's middle against the closed form (the same check
# as `tests/test_pure_shear.py`), the second optimises the electrode.
#
# Run: `python demos/pure_shear.py` (or `mpirun -n 2 python demos/pure_shear.py`;
# `--small` for a quick check). Output: `demos/output/pure_shear/`.

# %%
import sys
from pathlib import Path

try:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
except NameError:  # in a notebook: run from the demos folder
    pass
import _common  # noqa: E402  (imports dea_fenicsx first: VTK/DOLFINx load order)
import numpy as np  # noqa: E402
from scipy.optimize import brentq  # noqa: E402

from dea_fenicsx import load_config, optimize  # noqa: E402

args, overrides, max_iter = _common.case_args("pure_shear")
if args.small:  # the tests' coarse settings, at least 3 elements across the 20 mm height
    overrides = {"mesh.n": 40, "levelset.grid": 81, "levelset.smoothing_mm": 1.5}

# %% [markdown]
# ## The closed form: one root per voltage
#
# $s_3$ by a complex-step derivative of $W$ (exact to round-off), its root by bisection
# above $0.3 / (\lambda_x \lambda_y)$, the stable branch (as $\lambda_3 \to 0$ the field
# makes $s_3$ positive again).

# %%
cfg = load_config("pure-shear", overrides=overrides)
mu, kappa, eps = cfg.constants["mu"], cfg.constants["kappa"], cfg.permittivity
lx, ly = cfg.stretches


def energy(l1, l2, l3, field):
    """W (J/m^3) of the fully electroded membrane at the principal stretches."""
    J = l1 * l2 * l3
    i1bar = (l1**2 + l2**2 + l3**2) / J ** (2 / 3)
    return mu / 2 * (i1bar - 3) + kappa / 2 * (J - 1) ** 2 - eps / 2 * l1 * l2 / l3 * field**2


def partial(i, stretches, field):
    """dW / d lambda_i by complex step."""
    z = [complex(s) for s in stretches]
    z[i] += 1e-30j
    return float(np.imag(energy(*z, field)) / 1e-30)


def pure_shear(field):
    """(lambda_3, s_x, s_y) of homogeneous pure shear at the nominal field (V/m)."""
    l3 = brentq(lambda t: partial(2, (lx, ly, t), field), 0.3 / (lx * ly), 10.0, xtol=1e-15)
    return l3, partial(0, (lx, ly, l3), field), partial(1, (lx, ly, l3), field)


# %% [markdown]
# ## The solved middle of the strip
#
# The intuitive design's state at 0 and 6 kV with the whole strip electroded: the
# middle's stretches (central differences over 4 mm), its thickness stretch, and the
# free edge's midpoint, which the solved prestretch pulls inwards from the frame's
# $\lambda_x W / 2$.

# %%
from mpi4py import MPI  # noqa: E402

from dea_fenicsx.app.post import point_values  # noqa: E402
from dea_fenicsx.optim.analysis import Problem  # noqa: E402

rows = []
for kv in (0.0, cfg.voltage / 1e3):
    # the solver to 1e-11 and the prestretch in 4 steps: the check's, not the optimiser's
    strict = {"solver": {"petsc": {"snes_rtol": 1e-11}}, "loading.prestretch_steps": 4}
    c = load_config("pure-shear", overrides={**overrides, **strict, "loading.voltage_kV": kv})
    problem = Problem.build(c, MPI.COMM_WORLD)
    problem.solve(np.ones(problem.grid.shape))
    u, lam3 = problem.state.split()
    h, half = 2e-3, c.membrane.bounds[2]
    X = np.array([[h, 0.0], [-h, 0.0], [0.0, h], [0.0, -h], [0.0, 0.0], [half * (1 - 1e-9), 0.0]])
    x = X + point_values(u, X)[:, :2]
    l3 = float(point_values(lam3, X[4:5])[0, 0])
    ref = pure_shear(kv * 1e3 / c.thickness)
    row = {
        "voltage_kV": kv,
        "lambda_x": (x[0, 0] - x[1, 0]) / (2 * h),
        "lambda_y": (x[2, 1] - x[3, 1]) / (2 * h),
        "lambda_3": l3,
        "lambda_3_closed_form": ref[0],
        "lambda_3_error": l3 / ref[0] - 1,
        "s_x_closed_form_kPa": ref[1] / 1e3,
        "s_y_closed_form_kPa": ref[2] / 1e3,
        "free_edge_x_mm": x[5, 0] * 1e3,
        "frame_x_mm": lx * half * 1e3,
    }
    rows.append(row)
    _common.say(
        f"{kv:4.1f} kV: middle lambda = ({row['lambda_x']:.5f}, {row['lambda_y']:.5f}, "
        f"{l3:.5f}), closed form lambda_3 = {ref[0]:.5f} ({row['lambda_3_error']:+.1e}); "
        f"free edge at x = {row['free_edge_x_mm']:.3f} mm (frame: {row['frame_x_mm']:.1f} mm)"
    )
_common.write_csv(args.out / "pure_shear_middle.csv", rows)

# %% [markdown]
# ## The optimisation
#
# The intuitive design is the strip next to the free edge it pushes, of the case's area
# fraction: electrode where $X > X_0$. The optimiser starts from the perforated electrode
# (Fig. 4d) and holds the area at every step.

# %%
result = optimize(cfg, out=args.out / "run", callback=_common.every_tenth, max_iter=max_iter)
_common.case_summary(cfg, result)
_common.write_json(
    args.out / "pure_shear.json",
    {
        "middle": rows,
        "intuitive_mm": result.record["intuitive"]["objective_mm"],
        "optimized_mm": result.record["objective_mm"],
        "iterations": result.record["iterations"],
        "reason": result.record["reason"],
    },
)

# %% [markdown]
# ## What we measured
#
# Default settings, serial (the same under `mpirun -n 2`): the middle of the mounted strip
# at $(\lambda_x, \lambda_y) = (0.9994, 3.0000)$, $\lambda_3$ within $5.7 \cdot 10^{-4}$
# of the closed form at 0 kV and $1.9 \cdot 10^{-4}$ at 6 kV (what is left of the free
# edges' influence 60 mm away; on a 160 mm section $4 \cdot 10^{-5}$); the free edge's
# middle prestretched at $x = 55.19$ mm, not the frame's 60 mm, and at 56.32 mm fully
# electroded at 6 kV. The optimiser converges by the stop rule in 77 iterations: 1.0121 mm
# (smoothed electrode) against the intuitive strip's 0.9527 mm, +6.2 %. The optimised
# electrode leaves the clamped edges, where the clamps block its expansion, and gathers at
# mid-height next to the free edge.
