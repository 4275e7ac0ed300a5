"""Electrical Gibbs free energy (paper eq. 9-10), the total energy density and the
potential of the loads on glued bodies."""

import ufl

from dea_fenicsx.forms.materials import mechanical_energy


def smoothstep(s):
    """``1/2 + 15/16 s - 5/8 s^3 + 3/16 s^5``, the smoothed Heaviside on ``|s| < 1``.

    Plain arithmetic, so that the same polynomial serves UFL (here) and numpy (the design
    grid's area, ``dea_fenicsx.levelset.heaviside``).
    """
    return 0.5 + s * (15 / 16 - s**2 * (5 / 8 - 3 / 16 * s**2))


def smoothstep_derivative(s):
    """Derivative of :func:`smoothstep`: ``15/16 (1 - s^2)^2``."""
    return 15 / 16 * (1 - s**2) ** 2


def heaviside(phi, eps):
    """C2 smoothed Heaviside of a level-set value: 0 below -eps, 1 above eps.

    :func:`smoothstep` of ``s = phi/eps`` on ``|s| < 1``; twice continuously
    differentiable so that Taylor tests of the gradient show a clean rate 2.
    """
    s = phi / eps
    return ufl.conditional(
        ufl.le(s, -1.0), 0.0, ufl.conditional(ufl.ge(s, 1.0), 1.0, smoothstep(s))
    )


def electrical_gibbs(F, permittivity, E):
    """Electrical Gibbs free energy density ``W_e = -1/2 eps J (C^-1)_33 E^2`` (eq. 9).

    Args:
        F: 3 x 3 deformation gradient.
        permittivity: Permittivity (F/m).
        E: Nominal through-thickness field ``Phi / H`` (V/m).
    """
    C = F.T * F
    # J (C^-1)_33 = J cof(C)_33 / det C = cof(C)_33 / J: the same value for every F as the
    # inverse, without the symbolic 3 x 3 inverse, whose second derivative made most of
    # the tangent kernel
    return -0.5 * permittivity * (C[0, 0] * C[1, 1] - C[0, 1] * C[1, 0]) / ufl.det(F) * E**2


def total_energy_density(F, material, constants, permittivity, E, chi):
    """``W = W_u(F) + chi W_e(F, E)``: the Gibbs free energy density (J/m^3).

    Args:
        F: 3 x 3 deformation gradient.
        material: Material name, a key of ``MATERIALS``.
        constants: Material constants (``mu``, ``kappa`` and model extras) in SI.
        permittivity: Permittivity (F/m).
        E: Nominal field (V/m).
        chi: Electrode indicator in [0, 1] (1 inside the electrode).
    """
    return mechanical_energy(material, F, **constants) + chi * electrical_gibbs(F, permittivity, E)


def gibbs_energy(F, material, constants, permittivity, E, chi, thickness, dx):
    """Total Gibbs free energy of the membrane ``int_D H W dA`` (a UFL form)."""
    return thickness * total_energy_density(F, material, constants, permittivity, E, chi) * dx


def nominal_stress(F, material, constants, permittivity, E, chi):
    """Nominal (first Piola-Kirchhoff) stress ``s = dW/dF`` by ``ufl.diff``.

    Returns:
        The 3 x 3 UFL stress tensor, evaluated at ``F``.
    """
    Fv = ufl.variable(F)
    W = total_energy_density(Fv, material, constants, permittivity, E, chi)
    return ufl.diff(W, Fv)


def material_tangent(F, material, constants, permittivity, E, chi):
    """Material tangent ``C = ds/dF = d^2 W / dF dF`` (a 4th-order UFL tensor) at ``F``."""
    Fv = ufl.variable(F)
    W = total_energy_density(Fv, material, constants, permittivity, E, chi)
    return ufl.diff(ufl.diff(W, Fv), Fv)


def body_load_energy(u, u_rest, spring, force):
    """Potential of the springs and dead forces on glued bodies, per unit reference area
    (J/m^2): ``1/2 (u - u_rest) . S (u - u_rest) - f . u``.

    The membrane's Gibbs energy ``int_D H W dA`` is already integrated over the thickness
    (J), so a force in N on the membrane enters as it is: spread over a body of area A as
    the density ``f = F / A`` (N/m^2), ``int_body f . u dA = F . u_mean``. Likewise
    ``S = k P / A`` (N/m^3; ``P`` the projector on the spring's direction, or the identity)
    gives ``1/2 k`` times the body's mean of ``(P (u - u_rest))^2``: the spring on the
    mean displacement for a rigid body, and for a deformable one plus ``1/2 k`` times the
    body's variance of ``P u`` (ignorable for a glued plate, and needed to keep the form
    local: the square of a mean is not an integral).

    Args:
        u: In-plane displacement (m).
        u_rest: The displacement where the springs are at rest (m).
        spring: The 2 x 2 spring density ``S`` (cellwise).
        force: The force density ``f`` (cellwise 2-vector).
    """
    du = u - u_rest
    return 0.5 * ufl.dot(du, spring * du) - ufl.dot(force, u)
