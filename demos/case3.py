# %% [markdown]
# # Case III: four points move towards the centre
#
# A 40 x 40 x 1 mm VHB membrane, prestretched 3 x 3 and held by a rigid frame, carries an
# electrode $\Omega$ at 6 kV. We look for the electrode pattern that maximises the
# sum of the voltage-induced displacements of $p_i = (\pm 10, 0), (0, \pm 10)$ mm towards
# the centre (paper Section V-D, the shape-morphing driver of Section VII),
#
# $$\min_\Omega J = -\sum_{i=1}^4 T_i \cdot \big(u(p_i, \Phi) - u(p_i, 0)\big), \qquad
# T_i = -p_i / |p_i|, \qquad |\Omega| = f |D|,\ f = 0.35,$$
#
# subject to the equilibrium of the Gibbs free energy
# $\Pi(u, \lambda_3) = \int_D H\,[W_u(F) + \chi_\Omega W_e(F, \Phi/H)]\,dA$.
# The intuitive design covers everything outside the disk of radius 10 mm ($f = 0.80$).
# The optimiser starts from a perforated electrode (Fig. 4d), moves the level set with the
# Hamilton-Jacobi equation driven by the adjoint shape gradient, and holds the area at
# every step with an exact Lagrange multiplier (`optimization.method = "projected"`).
# The designs are then solved again with a sharp electrode on a conforming mesh.
#
# Run: `python demos/case3.py` (or `mpirun -n 2 python demos/case3.py`; `--small` for a
# quick check). Output: `demos/output/case3/`.

# %%
import sys
from pathlib import Path

try:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
except NameError:  # in a notebook: run from the demos folder
    pass
import _common  # noqa: E402  (imports dea_fenicsx first: VTK/DOLFINx load order)

from dea_fenicsx import load_config, optimize  # noqa: E402

args, overrides, max_iter = _common.case_args("case3")

# %% [markdown]
# ## The case, loaded with the Python API
#
# `load_config` reads the built-in case; `overrides` take the TOML keys of a case file in
# its units (with `--small`, the tests' coarse mesh and grid, and 3 iterations).

# %%
cfg = load_config("case3", overrides=overrides)

# %% [markdown]
# ## The optimisation
#
# `optimize` does what `dea-fenicsx optimize case3 --out DIR` does and writes the same
# files; the callback gets every accepted iteration's history row, solved state and level
# set (`_common.every_tenth` prints a line every 10 iterations).

# %%
result = optimize(cfg, out=args.out, callback=_common.every_tenth, max_iter=max_iter)
_common.case_summary(cfg, result)

# %% [markdown]
# ## What we measured
#
# The paper reports +25.28 % in experiments at 6 kV. With the defaults (serial, `bench
# --quality`): intuitive 12.401 mm sharp (sum of the four), optimised 14.346 mm sharp
# (+15.7 %; +172.1 % against the intuitive design's family at the same area f = 0.35),
# 184 iterations; the area constraint is active, so "at-most" gives the same design.
