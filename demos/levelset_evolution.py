# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Level-set evolution: holes that merge, holes that close
#
# The design variable of dea-fenicsx is a level-set function `phi` on a Cartesian grid over
# the membrane D = [-20, 20]^2 mm, positive on the electrode (`dea_fenicsx.levelset`).
# The optimiser moves the electrode boundary with the Hamilton-Jacobi equation
#
#     d(phi)/dt = |grad phi| V_n,
#
# where a positive normal speed `V_n` moves the boundary outward (the electrode grows).
# This demo starts from the initial design of the paper's Fig. 4d - an electrode with a
# regular array of small holes - and shows the topology changes the level-set method
# handles without any special treatment:
#
# 1. with a speed that is negative near the centre, the holes there grow and **merge**;
# 2. with a positive speed (fastest at the centre), the holes **shrink and vanish**.
#
# Between design iterations the level set is reinitialised to a signed distance function.
# Results go to `demos/output/levelset_evolution/`.

# %%
import sys
from pathlib import Path

import numpy as np
from scipy import ndimage

try:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
except NameError:  # in a notebook: run from the demos folder
    pass
import _common  # noqa: E402
from _common import COMM, say  # noqa: E402

from dea_fenicsx import levelset as ls  # noqa: E402

plt = _common.pyplot()
# the level set is replicated: every rank computes the same, rank 0 writes
args = _common.parse(
    _common.parser("Level-set evolution: holes that merge and close"), "levelset_evolution"
)
out = args.out
grid = ls.Grid.square(0.02, 41 if args.small else 81)  # 1 or 0.5 mm spacing
phi0 = ls.holes(grid, 5, 5, 0.0022)  # 25 holes of 2.2 mm radius
say(grid, "electrode area fraction", ls.exact_area(phi0, grid) / grid.total_area)


# %% [markdown]
# ## A design iteration
# One iteration = a few HJ sub-steps at CFL 0.5 with the speed frozen, then
# reinitialisation. We record the area fraction and the number of holes
# (connected components of `phi <= 0`, counted with `scipy.ndimage.label`).


# %%
def run(phi, vn, iterations, substeps=4):
    history, frames = [], [phi]
    for _ in range(iterations):
        phi = ls.reinitialize(ls.evolve(phi, vn, grid, steps=substeps), grid)
        history.append((ls.exact_area(phi, grid) / grid.total_area, ndimage.label(phi <= 0)[1]))
        frames.append(phi)
    return frames, np.array(history)


r = np.hypot(grid.X, grid.Y)
v_merge = -np.clip(1.0 - r / 0.014, 0.0, 1.0)  # negative near the centre: holes grow there
merge_frames, merge_hist = run(phi0, v_merge, 12)
v_close = 1.0 - 0.6 * r / r.max()  # positive everywhere, fastest at the centre
close_frames, close_hist = run(phi0, v_close, 9, substeps=2)
say("merging: holes per iteration", merge_hist[:, 1].astype(int).tolist())
say("closing: holes per iteration", close_hist[:, 1].astype(int).tolist())

# %% [markdown]
# ## Snapshots
# Electrode in black (as it would be painted), the zero contour in orange.


# %%
def show(frames, title, path):
    picks = [0, len(frames) // 3, 2 * len(frames) // 3, len(frames) - 1]
    fig, axes = plt.subplots(1, len(picks), figsize=(3.2 * len(picks), 3.4))
    ext = np.array(grid.extent) * 1e3
    fine = ls.Grid.square(0.02, 401)  # render the bilinear interpolant, not the nodes
    for ax, k in zip(axes, picks, strict=True):
        phi = frames[k]
        ax.imshow(
            ls.resample(grid, phi, fine) > 0,
            origin="lower",
            extent=ext,
            cmap="Greys",
            vmin=0,
            vmax=1,
        )
        for ring in ls.contours(phi, grid):
            ax.plot(ring[:, 0] * 1e3, ring[:, 1] * 1e3, color="tab:orange", lw=0.8)
        ax.set_title(f"iteration {k}: {ndimage.label(phi <= 0)[1]} holes")
        ax.set_xlabel("X (mm)")
    axes[0].set_ylabel("Y (mm)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if COMM.rank == 0:
    show(merge_frames, "negative speed near the centre: holes merge", out / "merging.png")
    show(close_frames, "positive speed: holes close", out / "closing.png")

# %% [markdown]
# ## Area fraction and number of holes


# %%
def plot_history(path):
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.4))
    for hist, label in ((merge_hist, "merging"), (close_hist, "closing")):
        a1.plot(np.arange(1, len(hist) + 1), hist[:, 0], marker="o", label=label)
        a2.plot(np.arange(1, len(hist) + 1), hist[:, 1], marker="o", label=label)
    a1.set_xlabel("iteration")
    a1.set_ylabel("electrode area fraction")
    a2.set_xlabel("iteration")
    a2.set_ylabel("holes (components of phi <= 0)")
    a1.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if COMM.rank == 0:
    plot_history(out / "history.png")

# %% [markdown]
# The final merged design is saved in the project's `levelset.npz` format (x, y, phi in
# metres) and can be read back with `ls.load_npz` or passed to
# `dea-fenicsx solve ... --design`.

# %%
if COMM.rank == 0:
    ls.save_npz(out / "levelset.npz", grid, merge_frames[-1])
    g2, phi2 = ls.load_npz(out / "levelset.npz")
    assert g2 == grid and np.array_equal(phi2, merge_frames[-1])
    say("wrote", sorted(p.name for p in out.iterdir()))
assert merge_hist[-1, 1] < merge_hist[0, 1] and close_hist[-1, 1] == 0
