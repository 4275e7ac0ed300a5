# %% [markdown]
# # A circular membrane: move an off-centre point outwards
#
# A disk $D = \{|X| < B\}$, $B = 20$ mm, of the VHB membrane (1 mm, 3 x 3 prestretch)
# is clamped on its edge, $x = \lambda_p X$ on $|X| = B$. An electrode $\Omega \subset D$ at
# 6 kV should move the point $P = (8, 0)$ mm as far as possible along $T = (1, 0)$,
#
# $$\min_\Omega J = -T \cdot \big(u_P(\Phi) - u_P(0)\big), \qquad |\Omega| = f\,|D|,
# \ f = 0.45,\ |D| = \pi B^2,$$
#
# subject to the equilibrium of the Gibbs free energy
# $\Pi(u, \lambda_3) = \int_D H\,[W_u(F) + \chi_\Omega W_e(F, \Phi/H)]\,dA$, the same
# model as the square's. The design grid spans the disk's bounding box and the electrode is
# confined to the disk: $\phi_D = \min(\phi, d_D)$, $d_D$ the signed distance to the edge,
# so that the area fraction is relative to $|D|$. The intuitive design is the left half
# $X < 0$ ($f = 0.5$); the same-area intuitive design is its half-plane moved to $f$.
#
# The finished designs are solved again with a sharp electrode on a gmsh mesh of the disk
# that conforms to the electrode's edge: each design's mask (`mask.dxf`, prestretched) is
# read back, mapped back to the reference disk and meshed conforming to its polygons
# (clipped to the disk, refined along them, $P$ a vertex); the headline improvement is
# that sharp one, the level set's own contour solved the same way beside it. The conforming
# path is checked on its own in `tests/test_conforming_outline.py`: a concentric disk
# electrode of radius $A$ against the radial ODE of the axisymmetric membrane,
#
# $$\frac{d(R\,s_1)}{dR} = s_2,\qquad \lambda_2 = \frac{r}{R},\qquad s_3 = 0,$$
#
# ($s_i = \partial W / \partial \lambda_i$ the nominal principal stresses), within 0.5 %
# at these default settings.
#
# Run: `python demos/circle.py` (or `mpirun -n 2 python demos/circle.py`; `--small` for a
# quick check). Output: `demos/output/circle/`, the files of `dea-fenicsx optimize circle`,
# with `mask.dxf` holding the disk's outline (layer `FRAME`) and the electrode cut to it.

# %%
import sys
from pathlib import Path

try:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
except NameError:  # in a notebook: run from the demos folder
    pass
import _common  # noqa: E402  (imports dea_fenicsx first: VTK/DOLFINx load order)

from dea_fenicsx import load_config, optimize  # noqa: E402
from dea_fenicsx.app.maskfile import read_dxf_area  # noqa: E402

args, overrides, max_iter = _common.case_args("circle")

# %% [markdown]
# ## The case
#
# `membrane.shape = "circle"` with `radius_mm = 20`; `membrane.clamped` defaults to the
# whole outline (`"outer"`). With `--small`, the tests' coarse mesh and grid and 3
# iterations.

# %%
cfg = load_config("circle", overrides=overrides)
_common.say(
    f"{cfg.name}: a disk of radius {cfg.membrane.outline.radius * 1e3:g} mm, clamped on "
    f"{', '.join(cfg.membrane.clamped)}, target {[v * 1e3 for v in cfg.targets[0].point]} mm"
)

# %% [markdown]
# ## The optimisation and the sharp check

# %%
result = optimize(cfg, out=args.out, callback=_common.every_tenth, max_iter=max_iter)
_common.case_summary(cfg, result)

# %% [markdown]
# ## The mask, read back
#
# The electrode is painted on the prestretched disk, of area $\lambda_p^2 \pi B^2$; the
# mask's electrode area over it is the design's area fraction.

# %%
if _common.COMM.rank == 0:  # rank 0 wrote it
    stretched = cfg.prestretch**2 * cfg.membrane.area * 1e6
    fraction = read_dxf_area(Path(result.out) / "mask.dxf") / stretched
    print(
        f"mask.dxf: electrode {fraction:.4f} of the prestretched disk "
        f"(design {result.record['area_fraction']:.4f})",
        flush=True,
    )

# %% [markdown]
# ## What we measured
#
# With the defaults (`mpirun -n 2`, mesh 40, grid 81), an earlier build: 124 iterations
# (converged). Sharp electrodes (the level sets' contours, before the masks were scored;
# the masks of today's 130-iteration run are within 0.01 % of them, README) on the
# conforming mesh: intuitive 2.807 mm, same-area intuitive 2.455 mm,
# optimised 5.786 mm (+106.2 %, +135.7 % against the same area); smoothed 2.790 / 2.439 /
# 5.608 mm (+101.0 %). The optimised electrode fills the disk's left part up to the target
# and the clamped edge: its sharp value lies 3.2 % above the smoothed one (the 0.5 mm
# Heaviside against the clamped edge). Re-solved on the conforming mesh twice as fine the
# sharp value rises by 0.10 %, at P2 by 0.15 % (5.7948 mm; P2 twice as fine 5.7949 mm).
