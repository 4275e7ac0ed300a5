# %% [markdown]
# # A two-degree-of-freedom positioner: two electrodes designed together
#
# One prestretched membrane carries two independently driven electrodes, A and B. The
# membrane centre $p$ must move along $+x$ when A is at 6 kV (B at 0) and along $+y$ when B
# is at 6 kV (A at 0): two load cases $k \in \{x, y\}$ with the objective
#
# $$J = \sum_k w_k J_k, \qquad J_k = -T_k\cdot\big(u_k(p) - u_{pre}(p)\big),$$
#
# where $u_k$ is the equilibrium of the Gibbs energy with electrical part
# $\sum_e \chi_e W_e(F, V_{k,e}/H)$. Each electrode has its own level set $\phi_e$, its own
# area $|\Omega_e| = f_e|D|$ ($f_e = 0.3$) held by its own exact multiplier, and the
# electrodes keep an insulating gap $g$ of `design.min_gap_mm` = 1 mm (prestretched),
# enforced as $\phi_a + \phi_b \le -g$ (`levelset.exclude`): an exact, state-independent
# projection of each move. The gradient $dJ/d\phi_e = \sum_k w_k\,dJ_k/d\phi_e$ comes from
# one adjoint solve per load case for both electrodes.
#
# The intuitive design is what a designer would draw: A the left strip, B the bottom strip,
# the corner where they cross split along its diagonal with the gap between the halves,
# each strip moved to $f_e$. Both designs are compared with sharp electrodes on a mesh that
# conforms to every electrode boundary, and by their *workspace*: the set of end-point
# positions reached for $(V_A, V_B) \in [0, 6]^2$ kV.
#
# Run: `python demos/positioner.py` (or under `mpirun -n 2`; `--small` for a quick check).
# Output: `demos/output/positioner/` (`run/` is the run folder of `dea-fenicsx optimize
# positioner`: `pattern.png`, `deformed.png`, `fields_x.png`/`fields_y.png` (each load
# case's strain, stress and field maps, with `.xdmf`), `mask.svg`/`.dxf` with one layer per
# electrode; `workspace.png`, `workspace.json` beside it).

# %%
import sys
from pathlib import Path

try:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
except NameError:  # in a notebook: run from the demos folder
    pass
import _common  # noqa: E402  (imports dea_fenicsx first: VTK/DOLFINx load order)

from dea_fenicsx import load_config, optimize  # noqa: E402
from dea_fenicsx.app import electrode_pictures, sweep_electrodes  # noqa: E402
from dea_fenicsx.optim.analysis import Problem  # noqa: E402
from dea_fenicsx.optim.optimizer import Optimizer  # noqa: E402

p = _common.parser("Two electrodes designed together: a planar positioner")
p.add_argument("--steps", type=int, default=6, help="voltage grid steps of the workspace")
args = _common.parse(p, "positioner")
small = {**_common.SMALL_CASE, "optimization.min_iter": 5} if args.small else {}
max_iter = 8 if args.small else None
steps = 2 if args.small else args.steps
say = _common.say

# %% [markdown]
# ## The optimisation
#
# The same command as `dea-fenicsx optimize positioner`; the callback prints a line every
# ten iterations with each load case's objective.

# %%
cfg = load_config("positioner", overrides=small)


def progress(row, state, phis):
    if row["iteration"] % 10 == 0:
        say(
            f"  iteration {row['iteration']:4d}: J = {row['objective_mm']:.4f} mm "
            f"(x {row['objective_x_mm']:.4f}, y {row['objective_y_mm']:.4f}), areas "
            f"{row['area_A']:.4f} {row['area_B']:.4f}"
        )


result = optimize(cfg, out=args.out / "run", max_iter=max_iter, callback=progress)
rec = result.record
gap = rec["mask_min_gap_mm"]
say(f"{rec['iterations']} iterations ({rec['reason']}), gap between the electrodes {gap:.3f} mm")

# %% [markdown]
# ## Motion per load case, sharp electrodes
#
# Each load case's directional displacement of the centre, intuitive against optimised,
# with the sharp electrodes of the conforming mesh (the smoothed values of the optimiser in
# brackets).

# %%
say(f"{'load case':>10} {'intuitive mm':>14} {'optimized mm':>14} {'gain':>8}")
for case, ref in zip(rec["load_cases"], rec["intuitive"]["load_cases"], strict=True):
    say(
        f"{case['name']:>10} {ref['objective_sharp_mm']:8.4f} ({ref['objective_mm']:.3f})"
        f" {case['objective_sharp_mm']:8.4f} ({case['objective_mm']:.3f})"
        f" {case['improvement_percent']:+7.1f} %"
    )

# %% [markdown]
# ## The workspace
#
# The end point's displacement over the $(N+1)^2$ grid of $(V_A, V_B)$ in $[0, 6]^2$ kV,
# sharp electrodes on a mesh conforming to them, the states continued from grid point to
# grid point; the workspace area is the shoelace area of
# the image of the grid's boundary (`dea-fenicsx sweep workspace` does the same from a run
# folder).

# %%
opt = Optimizer(Problem.build(cfg))
curves, areas = [], {}
for label, phis in (("optimized", result.phi), ("intuitive", opt.intuitive())):
    state = sweep_electrodes.design_state(opt, phis, sharp=True)
    pos = sweep_electrodes.workspace(state, (0, 1), (6e3, 6e3), steps, 0)
    areas[label] = sweep_electrodes.shoelace(sweep_electrodes.boundary(pos))
    curves.append((label, pos, areas[label]))
gain = 100 * (areas["optimized"] / areas["intuitive"] - 1)
say(
    f"workspace area: intuitive {areas['intuitive']:.3f} mm^2, optimized "
    f"{areas['optimized']:.3f} mm^2 ({gain:+.1f} %)"
)
if _common.COMM.rank == 0:
    electrode_pictures.workspace_png(
        curves, args.out / "workspace.png", "positioner: end-point workspace, 0-6 kV"
    )
_common.write_json(args.out / "workspace.json", {"areas_mm2": areas, "steps": steps})

# %% [markdown]
# The pictures: `run/pattern.png` (both designs, prestretched), `run/deformed.png` (each
# load case of the optimised design, the driven electrode solid), `run/fields_x.png` and
# `run/fields_y.png` (the Fig. 8 maps of each load case: the true field
# $E_t = V_e/(H\lambda_3)$ under the driven electrode only), `workspace.png`.
