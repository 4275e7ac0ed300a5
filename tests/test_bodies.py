"""Glued bodies: the [[bodies]] tables and their refusals, the level set confined out of a
body, a dead force in newtons against an independent linear plane-stress solution (on the
optimisation mesh and on the sharp check's conforming mesh), and a spring against the
stiffness a dead force measures."""

import dolfinx.fem.petsc
import numpy as np
import pytest
import ufl
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from dea_fenicsx import config
from dea_fenicsx.app.report import config_from_dict, config_to_dict
from dea_fenicsx.cases import domain_area
from dea_fenicsx.config import ConfigError
from dea_fenicsx.meshes import body_group
from dea_fenicsx.optim.analysis import Problem


def _raw(**changes) -> dict:
    raw = {
        "name": "plate-test",
        "bodies": [{"name": "plate", "center_mm": [0.0, 0.0], "radius_mm": 5.0}],
        "targets": [{"body": "plate", "direction": [1.0, 0.0]}],
        "mesh": {"n": 16},
        "levelset": {"grid": 41},
    }
    raw.update(changes)
    return raw


def test_bodies_parse_in_si_and_round_trip_config_json():
    raw = _raw(
        bodies=[
            {
                "name": "plate",
                "center_mm": [1.0, 2.0],
                "radius_mm": 5.0,
                "spring_N_per_mm": 0.2,
                "direction": [0.0, 2.0],
                "force_N": [0.1, 0.0],
            },
            {"name": "tab", "outline_mm": [[10, 10], [15, 10], [15, 14]], "shear_modulus_kPa": 90},
        ],
        targets=[
            {"body": "plate", "direction": [1.0, 0.0]},
            {"body": "tab", "rotation": True},
            {"point_mm": [-10.0, 0.0], "direction": [0.0, 1.0]},
        ],
    )
    cfg = config.from_dict(raw)
    plate, tab = cfg.bodies
    assert plate.spring == pytest.approx(200.0) and plate.direction == (0.0, 1.0)
    assert plate.shear_modulus == pytest.approx(1000 * 45e3)  # 1000 x the membrane's
    assert tab.shear_modulus == pytest.approx(90e3) and tab.spring == 0.0
    assert cfg.targets[0].point == pytest.approx((1e-3, 2e-3))  # the body's centroid
    assert cfg.targets[1].rotation and cfg.targets[1].point == pytest.approx((40 / 3e3, 34 / 3e3))
    assert config_from_dict(config_to_dict(cfg)) == cfg
    # without bodies config.json keeps its layout of before them
    plain = config_to_dict(config.load("case1"))
    assert "bodies" not in plain and set(plain["targets"][0]) == {"point", "direction"}


@pytest.mark.parametrize(
    ("changes", "key"),
    [
        (
            {"bodies": [{"name": "plate", "center_mm": [18.0, 0.0], "radius_mm": 5.0}]},
            "bodies[0].center_mm",
        ),
        (
            {
                "membrane": {"holes": [{"center_mm": [0.0, 0.0], "radius_mm": 8.0}]},
                "targets": [{"point_mm": [12.0, 0.0], "direction": [1.0, 0.0]}],
            },
            "bodies[0].center_mm",
        ),
        ({"targets": [{"point_mm": [1.0, 1.0], "direction": [1.0, 0.0]}]}, "targets[0].point_mm"),
        ({"targets": [{"body": "plat", "direction": [1.0, 0.0]}]}, "targets[0].body"),
        (
            {
                "bodies": [
                    {"name": "plate", "center_mm": [0, 0], "radius_mm": 5, "spring_N_per_mm": 0.0}
                ]
            },
            "bodies[0].spring_N_per_mm",
        ),
        (
            {
                "bodies": [
                    {"name": "plate", "center_mm": [0, 0], "radius_mm": 5, "spring_N_per_mm": -1.0}
                ]
            },
            "bodies[0].spring_N_per_mm",
        ),
        (
            {"targets": [{"body": "plate", "rotation": True, "direction": [1, 0]}]},
            "targets[0].direction",
        ),
    ],
    ids=[
        "outside",
        "over-hole",
        "point-in-body",
        "unknown-body",
        "zero-spring",
        "negative-spring",
        "rotation-direction",
    ],
)
def test_bad_bodies_are_refused_naming_the_key(changes, key):
    with pytest.raises(ConfigError, match=key.replace("[", r"\[").replace("]", r"\]")):
        config.from_dict(_raw(**changes))


def _refusal(changes) -> str:
    with pytest.raises(ConfigError) as err:
        config.from_dict(_raw(**changes))
    return str(err.value)


def test_zones_against_bodies_and_the_free_area():
    """A keep-in zone on a body is refused; the largest area fraction is of the free
    membrane (the square less the plate) less the plate and the keep-out zones grown by
    the smoothing, as the grid holds them."""
    text = _refusal({"design": {"keep_in": [{"center_mm": [6.0, 0.0], "radius_mm": 2.0}]}})
    assert "design.keep_in" in text and "overlaps or touches body 'plate'" in text, text
    eps = config.from_dict(_raw()).smoothing * 1e3
    free = 40.0**2 - np.pi * 5.0**2
    # a 38 x 11 mm band, grown by eps with round corners
    band = {"outline_mm": [[-19, -19], [19, -19], [19, -8], [-19, -8]]}
    allowed = free - np.pi * (2 * 5.0 * eps + eps**2) - (418 + 2 * eps * 49 + np.pi * eps**2)
    text = _refusal({"design": {"keep_out": [band]}, "optimization": {"area_fraction": 0.7}})
    assert "optimization.area_fraction" in text and "bodies and keep-out zones" in text, text
    bound = float(text.split("must be below ")[1].split(":")[0])
    assert bound == pytest.approx(allowed / free, rel=1e-3), text  # shapely's polygons


def test_the_level_set_grid_excludes_the_body_and_its_area():
    cfg = config.from_dict(_raw())
    from dea_fenicsx.cases import membrane_grid

    grid = membrane_grid(cfg)
    r = np.hypot(grid.X, grid.Y)
    # the body is a keep-out zone of the grid (``Grid.excluded``), the square its region:
    # an electrode everywhere is held levelset.smoothing_mm clear of it, and only there
    assert grid.region is None and len(grid.excluded) == 1
    eps = cfg.smoothing
    held = grid.hold(np.full(grid.shape, 1.0))
    assert np.all(held[r <= 5e-3] <= -eps + 1e-12)
    assert np.all(held[r > 5e-3 + eps + 1e-4] > 0)
    far = r > 5e-3 + eps + 1.0
    assert np.array_equal(held[far], np.ones(np.count_nonzero(far)))
    # the free area, relative to which area fractions count: the square less the plate
    free = 0.04**2 - np.pi * 0.005**2
    assert domain_area(cfg, grid) == pytest.approx(free, rel=2e-3)


def _linear_reference(cfg, data, force: np.ndarray) -> np.ndarray:
    """The body's mean displacement (m) under a dead force (N) by linear plane-stress
    elasticity on the mesh of ``data`` (the membrane's cells: the group ``membrane``, or
    ``electrode`` and ``passive`` of a conforming mesh), written here from E and nu:
    int H sigma(u) : eps(v) = F / A int_body v."""
    mesh = data.mesh
    mu, kappa = cfg.constants["mu"], cfg.constants["kappa"]
    E, nu = 9 * kappa * mu / (3 * kappa + mu), (3 * kappa - 2 * mu) / (2 * (3 * kappa + mu))
    ratio = cfg.bodies[0].shear_modulus / mu
    V = fem.VectorFunctionSpace(mesh, ("Lagrange", 1))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    dx = data.dx
    body = data.tag(body_group(0))
    area = mesh.comm.allreduce(fem.assemble_scalar(fem.form(1.0 * dx(body))), op=MPI.SUM)

    def sigma(w, scale):
        eps = ufl.sym(ufl.grad(w))
        return scale * E / (1 - nu**2) * ((1 - nu) * eps + nu * ufl.tr(eps) * ufl.Identity(2))

    H = cfg.thickness
    a = H * ufl.inner(sigma(u, ratio), ufl.grad(v)) * dx(body)
    for group in ("membrane", "electrode", "passive"):
        if group in data.names:
            a += H * ufl.inner(sigma(u, 1.0), ufl.grad(v)) * dx(data.tag(group))
    L = ufl.dot(fem.Constant(mesh, PETSc.ScalarType(tuple(force / area))), v) * dx(body)
    fdim = mesh.topology.dim - 1
    mesh.topology.create_connectivity(fdim, fdim + 1)
    facets = dolfinx.mesh.exterior_facet_indices(mesh.topology)
    bc = fem.dirichletbc(np.zeros(2), fem.locate_dofs_topological(V, fdim, facets), V)
    uh = dolfinx.fem.petsc.LinearProblem(
        a, L, [bc], petsc_options={"ksp_type": "preonly", "pc_type": "lu"}
    ).solve()
    mean = [fem.assemble_scalar(fem.form(uh[i] / area * dx(body))) for i in range(2)]
    return np.array(mesh.comm.allreduce(np.array(mean), op=MPI.SUM))


def _prestretched_mean(problem: Problem) -> np.ndarray:
    st = problem.state
    st.solve_prestretch()
    return st.fields.bodies.means(st.w_pre)[0, :2]


@pytest.mark.mpi
def test_a_dead_force_in_newtons_against_linear_plane_stress():
    """No prestretch, a small oblique force (strains ~1e-4): the nonlinear membrane's plate
    moves as the independent linear solution on the same mesh, so a force in N is the force
    on the membrane of thickness H (the 2D energy integrates H W)."""
    force = np.array([2e-3, -1e-3])
    raw = _raw(membrane={"prestretch": 1.0, "thickness_mm": 0.5})
    raw["bodies"][0].update(force_N=force.tolist(), shear_modulus_kPa=450.0)
    problem = Problem.build(config.from_dict(raw))
    moved = _prestretched_mean(problem)
    reference = _linear_reference(problem.cfg, problem.mesh_data, force)
    assert np.abs(reference).max() > 1e-6  # microns: a small-strain load
    assert moved == pytest.approx(reference, rel=1e-4)  # measured: 5e-6


@pytest.mark.mpi
def test_a_spring_against_the_stiffness_a_dead_force_measures():
    """The prestretched membrane's stiffness at the centred plate, K = F / delta from a small
    dead force; at 1 kV (a small electrical load) the isotropic spring k = K halves the
    plate's stroke, as a rigid body in the linear range does: delta_k = delta_0 K / (K + k)."""
    base = _raw(targets=[{"body": "plate", "direction": [1.0, 0.0]}], loading={"voltage_kV": 1.0})
    probe = _raw()
    probe["bodies"][0]["force_N"] = [1e-3, 0.0]
    free = Problem.build(config.from_dict(base))
    rest = _prestretched_mean(free)[0]
    pulled = _prestretched_mean(Problem.build(config.from_dict(probe)))[0]
    K = 1e-3 / (pulled - rest)
    phi = free.grid.X * 0 - (free.grid.X + 1e-3)  # the electrode on the left, off the plate
    free.solve(phi)
    stroke = free.state.directional_displacements()[0]
    sprung = _raw(targets=base["targets"], loading={"voltage_kV": 1.0})
    sprung["bodies"][0]["spring_N_per_mm"] = K * 1e-3
    held = Problem.build(config.from_dict(sprung))
    held.solve(phi)
    assert stroke > 1e-5
    assert held.state.directional_displacements()[0] == pytest.approx(
        stroke / 2, rel=2e-3
    )  # measured: 5e-4
    (spring,) = held.state.springs()
    d = spring["displacement_mm"][0] * 1e-3
    assert spring["spring_force_N"][0] == pytest.approx(-K * d, rel=1e-6)
    assert spring["spring_work_J"] == pytest.approx(
        0.5 * K * d**2 + 0.5 * K * (spring["displacement_mm"][1] * 1e-3) ** 2, rel=1e-6
    )


@pytest.mark.mpi
def test_a_body_is_never_electroded():
    """The whole mesh electroded: the plate's cells carry no electrode (the indicator is
    cut there), so the mesh's electrode area is the free membrane's; the whole grid
    electroded, the level set is held levelset.smoothing_mm clear of the plate (a
    keep-out zone of the grid), a ring of about ``2 pi R eps`` less."""
    problem = Problem.build(config.from_dict(_raw()))
    data = problem.mesh_data
    plate = data.mesh.comm.allreduce(
        fem.assemble_scalar(fem.form(1.0 * data.dx(data.tag(body_group(0))))), op=MPI.SUM
    )
    assert plate > 7e-5
    problem.state.design.x.array[:] = 1.0  # past the grid's hold: the state's own cut
    problem.state.design.x.scatter_forward()
    assert problem.state.area() == pytest.approx(0.04**2 - plate, rel=1e-12)
    problem.set_levelset(np.full(problem.grid.shape, 0.01))
    ring = 0.04**2 - plate - problem.state.area()
    eps = problem.cfg.smoothing
    # the smoothed Heaviside is odd about 1/2: 1 - H(s - eps) integrates to eps across
    # the ring; the P1 field of 1 mm cells resolves the 0.5 mm ring only roughly
    assert ring == pytest.approx(2 * np.pi * 5e-3 * eps, rel=0.25)  # measured: +11 %


def test_a_polygon_body_is_meshed_as_its_own_group_and_the_gap_is_not_widened():
    raw = _raw(
        bodies=[{"name": "tab", "outline_mm": [[4, -3], [10, -3], [10, 3], [6, 5]]}],
        targets=[{"body": "tab", "rotation": True}],
    )
    cfg = config.from_dict(raw)
    data = Problem.build(cfg).mesh_data
    area = data.mesh.comm.allreduce(
        fem.assemble_scalar(fem.form(1.0 * data.dx(data.tag(body_group(0))))), op=MPI.SUM
    )
    assert area == pytest.approx(cfg.bodies[0].area, rel=1e-12)  # straight edges: exact
    # the membrane along a body's edge barely stretches along it: the reference gap is the
    # prestretched one (the square's frame opens it by its prestretch 3)
    assert cfg.reference_gap == pytest.approx(1e-3)
    assert config.load("positioner").reference_gap == pytest.approx(1e-3 / 3)


def test_a_smaller_membrane_that_leaves_a_body_outside_is_refused():
    cfg = config.from_dict(_raw(bodies=[{"name": "plate", "center_mm": [12, 0], "radius_mm": 5}]))
    with pytest.raises(ConfigError, match=r"bodies\[0\]"):
        config.replace(cfg, side=0.03, prestretch=3.0)


def test_masks_carry_the_bodies_on_their_own_layer(tmp_path):
    import ezdxf

    from dea_fenicsx.app import mask, maskfile
    from dea_fenicsx.cases import membrane_grid

    cfg = config.from_dict(_raw())
    grid = membrane_grid(cfg)
    m = mask.electrode_mask(grid, -(grid.X + 2e-3), cfg, configuration="reference")
    (plate,) = m.bodies_mm
    assert mask.ring_area(plate) == pytest.approx(np.pi * 25.0, rel=1e-3)  # a 256-gon, mm^2
    path = mask.write_dxf(m, tmp_path / "mask.dxf")
    bodies = [e for e in ezdxf.readfile(path).modelspace() if e.dxf.layer == "BODIES"]
    assert len(bodies) == 1 and bodies[0].closed
    # the electrode's area read back is unchanged by the layer
    assert maskfile.read_dxf_area(path) == pytest.approx(m.area_mm2, rel=1e-9)
    # pattern.png's fraction is of the free area, result.json's (the body left out; it was
    # of the whole membrane: 0.388 beside 0.400)
    free = m.membrane_area_mm2 - mask.ring_area(plate)
    assert m.free_area_mm2 == pytest.approx(free, rel=1e-12)
    assert m.free_area_mm2 * 1e-6 == pytest.approx(
        cfg.membrane.area - sum(b.area for b in cfg.bodies), rel=1e-3
    )


@pytest.mark.mpi
def test_a_dead_force_on_the_conforming_mesh_against_linear_plane_stress():
    """The sharp check's mesh (a half-plane electrode conforming, the plate its own group):
    the plate is there with its material and its dead force, and moves as the independent
    linear solution on that mesh; the electrode's cells stay off the plate."""
    from dea_fenicsx.optim.verify import conforming_state

    force = np.array([2e-3, -1e-3])
    raw = _raw(membrane={"prestretch": 1.0, "thickness_mm": 0.5})
    raw["bodies"][0].update(force_N=force.tolist(), shear_modulus_kPa=450.0)
    cfg = config.from_dict(raw)
    grid = Problem.build(cfg).grid
    state = conforming_state(cfg, grid, -(grid.X + 1e-3))  # the electrode left of x = -1 mm
    data = state.mesh_data
    assert np.intersect1d(data.cells("electrode"), data.cells(body_group(0))).size == 0
    state.solve_prestretch()
    moved = state.fields.bodies.means(state.w_pre)[0, :2]
    reference = _linear_reference(cfg, data, force)
    assert np.abs(reference).max() > 1e-6
    assert moved == pytest.approx(reference, rel=1e-5)  # measured: 8e-7, serial and 2 ranks


@pytest.mark.mpi
def test_a_glued_body_is_prestretched_by_continuation_to_a_stable_state():
    """The homogeneous guess stretches a glued body as the membrane: Newton from it
    diverged at stretches of 2.38 to 2.6 with a body 1000 x stiffer (2.3 and 2.7 solved),
    each halving restarting from it. The prestretch 2.5 solves in the configured steps,
    each from the last state stretched, to the state of an 8-step ramp (another path to
    the same equilibrium), where the tangent is positive definite: no limit point."""
    from dea_fenicsx.state.stability import TangentSpectrum

    raw = _raw(membrane={"prestretch": 2.5}, mesh={"n": 8})
    raw["bodies"][0].update(center_mm=[8.0, 0.0], radius_mm=4.0)
    states = []
    for steps in (2, 8):
        cfg = config.from_dict({**raw, "loading": {"prestretch_steps": steps}})
        st = Problem.build(cfg).state
        info = st.solve_prestretch()
        assert (info.steps, info.halvings) == (steps, 0)
        states.append(st)
    coarse, fine = states
    # measured: 9e-13 apart (the SNES's tolerance), serial and 2 ranks
    np.testing.assert_allclose(coarse.w.x.array, fine.w.x.array, rtol=0, atol=1e-10)
    moved = coarse.fields.bodies.means(coarse.w_pre)[0, 0]
    assert moved == pytest.approx(1.5 * 8e-3, rel=0.1)  # the frame's map at its centre: +4 %
    assert TangentSpectrum(coarse).smallest() > 0


@pytest.mark.mpi
def test_a_stiff_bodys_outline_is_drawn_round_on_the_prestretched_mask():
    """A plate of radius 4 mm on a 60 x 30 mm strip clamped at its long sides, prestretched
    1.5 x 2.5, at 16 x 16: the mask's BODIES outline is the plate's, barely stretched (the
    plate is 1000 times stiffer) and round. Its points on the true circle lay, between the
    mesh's vertices on it, in the membrane's cells and took the membrane's stretch: the
    outline was scalloped (a lab's puck at 18 x 18: 0.75 mm)."""
    from dea_fenicsx.app import mask
    from dea_fenicsx.cases import membrane_grid

    raw = _raw(
        membrane={
            "shape": "rectangle",
            "width_mm": 60.0,
            "height_mm": 30.0,
            "clamped": ["top", "bottom"],
            "prestretch": [1.5, 2.5],
        },
        bodies=[{"name": "plate", "center_mm": [12.0, 0.0], "radius_mm": 4.0}],
    )
    cfg = config.from_dict(raw)
    forward = mask.prestretch_map(Problem.build(cfg).state)
    grid = membrane_grid(cfg)
    m = mask.electrode_mask(grid, -(grid.X + 2e-3), cfg, mapping=forward)
    (plate,) = m.bodies_mm
    centre = plate[:-1].mean(axis=0)
    radius = np.hypot(*(plate[:-1] - centre).T)
    assert np.ptp(radius) < 0.02 * 4.0, np.ptp(radius)  # round to 2 % of its radius
    assert radius.mean() == pytest.approx(4.0, rel=0.02)  # a stiff plate, barely stretched
