"""Plane-stress membrane kinematics: in-plane displacement plus a thickness stretch."""

import ufl


def deformation_gradient(u, lambda3):
    """Three-dimensional deformation gradient of the membrane.

    Args:
        u: In-plane displacement (a 2-vector UFL expression on a 2-D mesh).
        lambda3: Thickness stretch (scalar UFL expression).

    Returns:
        ``F = [[I + grad u, 0], [0, lambda3]]`` as a 3 x 3 UFL tensor.
    """
    g = ufl.grad(u)
    return ufl.as_matrix(
        [
            [1 + g[0, 0], g[0, 1], 0],
            [g[1, 0], 1 + g[1, 1], 0],
            [0, 0, lambda3],
        ]
    )


def in_plane(A):
    """The 2 x 2 in-plane block of a 3 x 3 tensor."""
    return ufl.as_matrix([[A[0, 0], A[0, 1]], [A[1, 0], A[1, 1]]])
