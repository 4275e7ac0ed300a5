"""Shared test set-up: import the package first (it fixes the VTK/DOLFINx load order)."""

import dea_fenicsx  # noqa: F401
