# %% [markdown]
# # Case I: move the centre of the membrane to the right
#
# A 40 x 40 x 1 mm VHB membrane, prestretched 3 x 3 and held by a rigid frame, carries an
# electrode $\Omega$ at 6 kV. We look for the electrode pattern that maximises the
# voltage-induced horizontal displacement of the centre $O$ (paper Section V-B),
#
# $$\min_\Omega J = -T_O \cdot \big(u_O(\Phi) - u_O(0)\big), \qquad T_O = (1, 0),
# \qquad |\Omega| = f |D|,\ f = 0.45,$$
#
# subject to the equilibrium of the Gibbs free energy
# $\Pi(u, \lambda_3) = \int_D H\,[W_u(F) + \chi_\Omega W_e(F, \Phi/H)]\,dA$.
# The intuitive design puts the electrode on the left half $X < 0$ ($f = 0.5$).
# The optimiser starts from a perforated electrode (Fig. 4d), moves the level set with the
# Hamilton-Jacobi equation driven by the adjoint shape gradient, and holds the area at
# every step with an exact Lagrange multiplier (`optimization.method = "projected"`).
# The designs are then solved again with a sharp electrode on a conforming mesh.
#
# Run: `python demos/case1.py` (or `mpirun -n 2 python demos/case1.py`; `--small` for a
# quick check). Output: `demos/output/case1/`.

# %%
import sys
from pathlib import Path

try:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
except NameError:  # in a notebook: run from the demos folder
    pass
import _common  # noqa: E402  (imports dea_fenicsx first: VTK/DOLFINx load order)

from dea_fenicsx import load_config, optimize  # noqa: E402

args, overrides, max_iter = _common.case_args("case1")

# %% [markdown]
# ## The case, loaded with the Python API
#
# `load_config` reads the built-in case; `overrides` take the TOML keys of a case file in
# its units (with `--small`, the tests' coarse mesh and grid, and 3 iterations).

# %%
cfg = load_config("case1", overrides=overrides)

# %% [markdown]
# ## The optimisation
#
# `optimize` does what `dea-fenicsx optimize case1 --out DIR` does and writes the same
# files; the callback gets every accepted iteration's history row, solved state and level
# set (`_common.every_tenth` prints a line every 10 iterations).

# %%
result = optimize(cfg, out=args.out, callback=_common.every_tenth, max_iter=max_iter)
_common.case_summary(cfg, result)

# %% [markdown]
# ## What we measured
#
# The paper reports more than +14 % over the intuitive design (ABAQUS, 3-D elements); our
# plane-stress membrane model gives less. With the defaults (serial, `bench --quality`):
# intuitive 6.333 mm sharp, optimised 6.693 mm sharp (+5.7 %; +22.5 % against the
# intuitive half-plane moved to the same area f = 0.45), 200 iterations. With
# `overrides={"optimization.area_constraint": "at-most"}` the area settles at 0.338 and
# the design gives 6.951 mm (+9.8 %).
