"""Field maps (Fig. 8) against closed-form principal values, XDMF content, and the pictures."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest
import ufl

from dea_fenicsx import config
from dea_fenicsx.app import evolution, post, render
from dea_fenicsx.optim.analysis import Problem

CFG = config.replace(config.load("case1"), mesh_n=8)


def _energy(l1, l2, l3, chi, E, mu=45e3, kappa=2.35e6, eps=4.0e-11):
    """Neo-Hookean + electrical Gibbs energy in principal stretches (paper eq. 7-10)."""
    J = l1 * l2 * l3
    I1bar = (l1**2 + l2**2 + l3**2) / J ** (2 / 3)
    return mu / 2 * (I1bar - 3) + kappa / 2 * (J - 1) ** 2 - 0.5 * eps * chi * l1 * l2 / l3 * E**2


def _principal_nominal_stress(l1, l2, l3, chi, E, h=1e-6):
    """``s_i = dW/dlambda_i`` by central differences."""
    s1 = (_energy(l1 + h, l2, l3, chi, E) - _energy(l1 - h, l2, l3, chi, E)) / (2 * h)
    s2 = (_energy(l1, l2 + h, l3, chi, E) - _energy(l1, l2 - h, l3, chi, E)) / (2 * h)
    return s1, s2


@pytest.fixture(scope="module")
def problem():
    return Problem.build(CFG)


@pytest.mark.mpi
def test_field_maps_of_a_homogeneous_state(problem):
    """Full electrode in the rigid frame: the state stays homogeneous, lambda = 3."""
    full = np.full(problem.grid.shape, 0.01)
    problem.solve(full, voltage=6e3, warm=False)
    lam3 = problem.state.w.x.array[problem.state.L_to_W]
    assert np.ptp(lam3) < 1e-9
    l3 = float(lam3[0])
    l3_pre = float(problem.state.w_pre[problem.state.L_to_W][0])
    maps = {k: f.x.array for k, f in post.field_maps(problem.state).items()}
    # strains are measured from the prestretched state: in-plane nothing moves
    np.testing.assert_allclose(maps["strain_max"], 0.0, atol=1e-10)
    np.testing.assert_allclose(maps["strain_min"], 0.0, atol=1e-10)
    np.testing.assert_allclose(maps["thickness_strain"], l3 / l3_pre - 1, atol=1e-12)
    assert l3 / l3_pre - 1 < -0.01  # the field thins the membrane
    E = 6e3 / CFG.thickness
    np.testing.assert_allclose(maps["true_field_MV_m"], E / l3 * 1e-6, rtol=1e-12)
    s1, _ = _principal_nominal_stress(3.0, 3.0, l3, 1.0, E)
    np.testing.assert_allclose(maps["stress_max_kPa"], s1 * 1e-3, rtol=1e-5)
    np.testing.assert_allclose(maps["stress_min_kPa"], s1 * 1e-3, rtol=1e-5)


@pytest.mark.mpi
def test_field_maps_match_principal_values_of_a_general_state(problem):
    """Intuitive design at 6 kV: principal strains from numpy eigenvalues of C and principal
    nominal stresses dW/dlambda_i (finite differences of the energy in principal stretches)
    agree with the UFL maps cell by cell."""
    problem.solve(problem.intuitive(), warm=False)
    st = problem.state
    F = st.F
    comp = {
        f"F{i}{j}": post.cellwise(st, F[i, j], f"F{i}{j}").x.array for i in (0, 1) for j in (0, 1)
    }
    _, lam3 = ufl.split(st.w)
    l3 = post.cellwise(st, lam3, "l3").x.array
    chi = post.cellwise(st, st.chi, "chi").x.array
    F2 = np.stack(
        [np.stack([comp["F00"], comp["F01"]], -1), np.stack([comp["F10"], comp["F11"]], -1)], -2
    )
    C = np.einsum("nki,nkj->nij", F2, F2)
    w, _ = np.linalg.eigh(C)
    l_min, l_max = np.sqrt(w[:, 0]), np.sqrt(w[:, 1])
    # strains relative to the (homogeneous) prestretched state: F F_pre^-1 = F / 3 in-plane
    w_rel, _ = np.linalg.eigh(C / CFG.prestretch**2)
    maps = {k: f.x.array for k, f in post.field_maps(st).items()}
    np.testing.assert_allclose(maps["strain_max"], np.sqrt(w_rel[:, 1]) - 1, atol=1e-10)
    np.testing.assert_allclose(maps["strain_min"], np.sqrt(w_rel[:, 0]) - 1, atol=1e-10)
    E = CFG.voltage / CFG.thickness
    s_a, s_b = _principal_nominal_stress(l_max, l_min, l3, chi, E)
    tol = 1e-5 * np.abs(s_a).max()
    np.testing.assert_allclose(maps["stress_max_kPa"] * 1e3, np.maximum(s_a, s_b), atol=tol)
    np.testing.assert_allclose(maps["stress_min_kPa"] * 1e3, np.minimum(s_a, s_b), atol=tol)
    np.testing.assert_allclose(maps["true_field_MV_m"], chi * E / l3 * 1e-6, rtol=1e-12)
    # the electrode side is thinner, so the true field exceeds the nominal field
    assert maps["true_field_MV_m"].max() > E * 1e-6


def test_xdmf_has_state_and_maps(problem, tmp_path):
    problem.solve(problem.intuitive(), warm=False)
    post.write_xdmf(problem.state, tmp_path / "f.xdmf", post.field_maps(problem.state))
    attributes = ET.parse(tmp_path / "f.xdmf").iter("Attribute")
    names = {a.get("Name"): a.get("Center") for a in attributes}
    assert names["u_mm"] == "Node" and names["u_induced_mm"] == "Node" and names["chi"] == "Node"
    assert names["lambda3"] == "Cell"
    assert set(post.FIELD_MAPS) <= set(names)
    assert (tmp_path / "f.h5").stat().st_size > 1000


def test_shared_colour_scale():
    def view(lo, hi):
        return render.MembraneView(
            title="",
            x=np.zeros((2, 3)),
            cells=np.zeros((0, 3), dtype=int),
            cell_type=5,
            colour=np.array([lo, hi]),
            colour_label="c",
            chi=np.zeros(2),
            targets=np.zeros((1, 2)),
            targets_pre=np.zeros((1, 2)),
            directions=np.array([[1.0, 0.0]]),
            half_mm=60.0,
        )

    assert render.shared_clim([view(-1.0, 2.0), view(0.5, 7.0)]) == (-1.0, 7.0)


def test_the_default_install_writes_the_evolution_mp4(tmp_path):
    """imageio-ffmpeg is a declared dependency: the MP4 is written, not skipped, and its
    frames show the pattern of the GIF's."""
    import imageio.v3 as iio

    from dea_fenicsx import levelset

    grid = levelset.Grid.square(0.02, 21)
    x, y = np.meshgrid(grid.x, grid.y)
    frames = [(f"it {i}", np.hypot(x, y) - r) for i, r in enumerate((0.004, 0.007, 0.010))]
    gif, mp4 = tmp_path / "evolution.gif", tmp_path / "evolution.mp4"
    written = evolution.animation(frames, grid, 20.0, gif, mp4, size=64)
    assert written == [gif, mp4]
    video = iio.imread(mp4, index=None, plugin="FFMPEG")
    still = iio.imread(gif, index=None)
    # the frames, then the final design held for a second (8 frames at 8 fps)
    assert video.shape[0] == len(frames) + 8 and video.shape[1:3] == (64, 64)
    # lossy codec: the last frame close to the GIF's on average
    assert np.abs(video[-1].astype(float) - still[-1][..., :3].astype(float)).mean() < 12
    assert video[-1].std() > 20  # not blank


def test_pattern_thumbnails_draw_an_outline_membrane_and_its_confined_electrode():
    """The history and animation frames of the circle: electrode everywhere in phi, drawn
    only inside the disk (the corners outside are the background), the disk's edge drawn."""
    from matplotlib.colors import to_rgb

    from dea_fenicsx.cases import membrane_grid

    grid = membrane_grid(config.load("circle", overrides={"levelset.grid": 41}))
    image = evolution._frame(grid, np.full(grid.shape, 0.01), 20.0, "", 200).astype(float) / 255
    electrode = np.array(to_rgb(render.ELECTRODE_COLOUR))
    # the square axes: 176 px high from 4 px above the bottom, centred across (12-188 px)
    centre = image[200 - 4 - 88, 100]
    corner = image[200 - 4 - 8, 12 + 8]
    assert np.allclose(centre, electrode, atol=0.02)
    assert not np.allclose(corner, electrode, atol=0.2)


def test_the_prestretched_view_spans_the_framed_bounding_box():
    """The pictures' prestretched extent is the frame's map of the bounding box: the
    square's lambda L / 2, the pure-shear strip's max(1 x 60, 3 x 10) = 60 mm (the larger
    side times the larger stretch gave 180 mm)."""
    from dea_fenicsx import config

    assert config.load("case1").membrane.framed_half == pytest.approx(0.06, rel=1e-15)
    assert config.load("pure-shear").membrane.framed_half == pytest.approx(0.06, rel=1e-15)
    strip = config.load("pure-shear", overrides={"membrane.prestretch": [1.0, 9.0]})
    assert strip.membrane.framed_half == pytest.approx(0.09, rel=1e-15)


def test_the_pictures_of_several_electrodes_draw_the_membrane_and_its_zones():
    """The several electrodes' pattern panel draws the membrane's own outline (a circle,
    not the bounding square) and its zones, as the one electrode's does."""
    from dea_fenicsx import config
    from dea_fenicsx.app import electrode_pictures, mask
    from dea_fenicsx.optim.analysis import design_grid

    keep_out = [{"center_mm": [4.0, 0.0], "radius_mm": 3.0}]
    cfg = config.load("circle", overrides={"design.keep_out": keep_out})
    grid = design_grid(cfg)
    masks = {"A": mask.electrode_mask(grid, -grid.X, cfg, "reference")}
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure()
    ax = fig.subplots()
    electrode_pictures._draw_masks(ax, masks)
    membrane = ax.patches[0].get_path().vertices
    assert np.max(np.hypot(*membrane.T)) == pytest.approx(20.0, rel=1e-9)
    assert np.min(np.hypot(*membrane[:-1].T)) == pytest.approx(20.0, rel=1e-3)  # no corner
    (zone,) = ax.lines
    np.testing.assert_allclose(np.hypot(zone.get_xdata() - 4.0, zone.get_ydata()), 3.0, rtol=1e-3)
    plt.close(fig)


def test_the_history_of_a_short_run_ticks_whole_iterations(tmp_path, monkeypatch):
    """A run of 3 iterations: the shared iteration axis ticks 0, 1, 2 (matplotlib's own
    choice put ticks at 0.25-steps); the strip shows the snapshots' iterations."""
    from dea_fenicsx import levelset

    figures = []

    def keep(w, h):
        figures.append(render._figure(w, h))
        return figures[-1]

    monkeypatch.setattr(evolution, "_figure", keep)
    grid = levelset.Grid.square(0.02, 21)
    x, y = np.meshgrid(grid.x, grid.y)
    history = {
        "iteration": np.arange(3.0),
        "objective_mm": np.array([1.0, 1.5, 1.7]),
        "area_fraction": np.array([0.5, 0.42, 0.4]),
        "lagrange_multiplier": np.array([0.0, 0.1, 0.2]),
    }
    snapshots = [(k, np.hypot(x, y) - 0.005 - 0.001 * k) for k in range(3)]
    evolution.history_png(history, snapshots, grid, 20.0, tmp_path / "history.png", 0.4)
    (fig,) = figures
    fig.canvas.draw()
    ticks = [t for t in fig.axes[2].get_xticks() if 0 <= t <= 2]
    assert len(ticks) >= 2 and all(float(t).is_integer() for t in ticks), ticks
    assert (tmp_path / "history.png").stat().st_size > 1000


def test_the_pictures_outline_a_glued_body():
    """The plate's body (a disk of 5 mm, 1000 x stiffer: barely stretched when actuated)
    outlined in the deformed and field pictures: its cells' outer edges, a closed curve of
    the disk's perimeter around its centre; none without a body."""
    cfg = config.replace(config.load("plate"), mesh_n=16)
    problem = Problem.build(cfg)
    problem.solve(problem.intuitive()[0])  # electrode A's design
    view = render.membrane_view(problem.state)
    from dea_fenicsx.app import electrode_pictures

    points = np.array([t.point for t in cfg.targets])
    panel = electrode_pictures.gather_actuated(problem.state, cfg.load_cases[0], points)
    square = Problem.build(CFG)
    square.solve(square.intuitive())
    plain = render.membrane_view(square.state)
    if view is None:  # another rank
        return
    edges = view.body_outline()
    assert view.body.sum() > 10 and len(edges) > 10
    length = np.hypot(*(edges[:, 1] - edges[:, 0]).T).sum()
    assert length == pytest.approx(2 * np.pi * 5.0, rel=0.03)
    # every vertex of the outline is the end of exactly two of its edges: a closed curve
    _, count = np.unique(edges.reshape(-1, 2).round(9), axis=0, return_counts=True)
    assert np.all(count == 2)
    radius = np.hypot(*(edges.reshape(-1, 2) - edges.reshape(-1, 2).mean(axis=0)).T)
    assert radius.max() <= 5.0 * 1.02 and radius.min() >= 5.0 * 0.9
    # the several electrodes' deformed.png: the same outline
    np.testing.assert_allclose(panel["bodies"], edges, rtol=0, atol=1e-12)
    assert not plain.body.any() and plain.body_outline().shape == (0, 2, 2)
