"""Compressible hyperelastic strain energy densities W_u(F) (paper eq. 7-8, Remark 3).

Each function takes the 3 x 3 deformation gradient and material constants (floats or UFL
constants, SI units) and returns a scalar UFL expression in J/m^3.
"""

import ufl


def _invariants(F):
    J = ufl.det(F)
    C = F.T * F
    I1bar = ufl.tr(C) / J ** (2 / 3)
    return J, C, I1bar


def neo_hookean(F, mu, kappa, **_):
    """Generalised neo-Hookean model of the paper, eq. (7)-(8).

    ``W = mu/2 (I1bar - 3) + kappa/2 (J - 1)^2`` with ``I1bar = tr(C) / J^(2/3)``.
    """
    J, _, I1bar = _invariants(F)
    return mu / 2 * (I1bar - 3) + kappa / 2 * (J - 1) ** 2


def mooney_rivlin(F, mu, kappa, mr_ratio=0.2, **_):
    """Compressible Mooney-Rivlin model with the same volumetric term.

    ``W = mu1/2 (I1bar - 3) + mu2/2 (I2bar - 3) + kappa/2 (J - 1)^2`` with
    ``mu1 = (1 - r) mu``, ``mu2 = r mu`` so that ``mu`` stays the initial shear modulus.
    """
    J, C, I1bar = _invariants(F)
    I2bar = 0.5 * (ufl.tr(C) ** 2 - ufl.tr(C * C)) / J ** (4 / 3)
    mu1 = (1 - mr_ratio) * mu
    mu2 = mr_ratio * mu
    return mu1 / 2 * (I1bar - 3) + mu2 / 2 * (I2bar - 3) + kappa / 2 * (J - 1) ** 2


def gent(F, mu, kappa, jm=100.0, **_):
    """Compressible Gent model: ``W = -mu Jm/2 ln(1 - (I1bar - 3)/Jm) + kappa/2 (J - 1)^2``.

    Tends to the neo-Hookean model as ``Jm -> infinity``.
    """
    J, _, I1bar = _invariants(F)
    return -mu * jm / 2 * ufl.ln(1 - (I1bar - 3) / jm) + kappa / 2 * (J - 1) ** 2


MATERIALS = {"neo-hookean": neo_hookean, "mooney-rivlin": mooney_rivlin, "gent": gent}


def mechanical_energy(name, F, **constants):
    """Dispatch by material name (``neo-hookean``, ``mooney-rivlin``, ``gent``)."""
    try:
        model = MATERIALS[name]
    except KeyError as err:
        raise ValueError(f"unknown material {name!r}; known: {sorted(MATERIALS)}") from err
    return model(F, **constants)
