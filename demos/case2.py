# %% [markdown]
# # Case II: move a point towards an arbitrary direction
#
# A 40 x 40 x 1 mm VHB membrane, prestretched 3 x 3 and held by a rigid frame, carries an
# electrode $\Omega$ at 6 kV. We look for the electrode pattern that maximises the
# voltage-induced displacement of $A = (5, 5)$ mm along $30^\circ$ (paper Section V-C),
#
# $$\min_\Omega J = -T_A \cdot \big(u_A(\Phi) - u_A(0)\big), \qquad
# T_A = (\cos 30^\circ, \sin 30^\circ), \qquad |\Omega| = f |D|,\ f = 0.65,$$
#
# subject to the equilibrium of the Gibbs free energy
# $\Pi(u, \lambda_3) = \int_D H\,[W_u(F) + \chi_\Omega W_e(F, \Phi/H)]\,dA$.
# The intuitive design is the half-plane behind $A$, $(X - A)\cdot T_A < 0$.
# The optimiser starts from a perforated electrode (Fig. 4d), moves the level set with the
# Hamilton-Jacobi equation driven by the adjoint shape gradient, and holds the area at
# every step with an exact Lagrange multiplier (`optimization.method = "projected"`).
# The designs are then solved again with a sharp electrode on a conforming mesh.
#
# Run: `python demos/case2.py` (or `mpirun -n 2 python demos/case2.py`; `--small` for a
# quick check). Output: `demos/output/case2/`.

# %%
import sys
from pathlib import Path

try:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
except NameError:  # in a notebook: run from the demos folder
    pass
import _common  # noqa: E402  (imports dea_fenicsx first: VTK/DOLFINx load order)

from dea_fenicsx import load_config, optimize  # noqa: E402

args, overrides, max_iter = _common.case_args("case2")

# %% [markdown]
# ## The case, loaded with the Python API
#
# `load_config` reads the built-in case; `overrides` take the TOML keys of a case file in
# its units (with `--small`, the tests' coarse mesh and grid, and 3 iterations).

# %%
cfg = load_config("case2", overrides=overrides)

# %% [markdown]
# ## The optimisation
#
# `optimize` does what `dea-fenicsx optimize case2 --out DIR` does and writes the same
# files; the callback gets every accepted iteration's history row, solved state and level
# set (`_common.every_tenth` prints a line every 10 iterations).

# %%
result = optimize(cfg, out=args.out, callback=_common.every_tenth, max_iter=max_iter)
_common.case_summary(cfg, result)

# %% [markdown]
# ## What we measured
#
# The paper reports 4.58 -> 5.80 mm (+26.6 %, ABAQUS, 3-D elements). With the defaults
# (serial, `bench --quality`): intuitive 5.735 mm sharp, optimised 6.134 mm sharp (+6.9 %;
# +18.1 % at the same area f = 0.65), 152 iterations; "at-most" settles at area 0.512 and
# 6.494 mm (+13.2 %).
