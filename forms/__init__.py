"""Pure UFL statement of the DEA membrane physics (no dolfinx or PETSc here).

One Gibbs free energy density per material; the nominal stress comes from ``ufl.diff`` on a
``ufl.variable``, residual, tangent and sensitivities from ``ufl.derivative`` in the caller.
"""

from dea_fenicsx.forms.energy import (
    body_load_energy,
    electrical_gibbs,
    gibbs_energy,
    heaviside,
    material_tangent,
    nominal_stress,
    total_energy_density,
)
from dea_fenicsx.forms.kinematics import deformation_gradient, in_plane
from dea_fenicsx.forms.materials import (
    MATERIALS,
    gent,
    mechanical_energy,
    mooney_rivlin,
    neo_hookean,
)
from dea_fenicsx.forms.viscoelastic import (
    PRESETS,
    VISCOUS_MODELS,
    Branch,
    backward_euler_residual,
    branch_energy,
    dissipation,
    viscoelastic_energy_density,
    viscoelastic_stress,
    viscous_components,
    viscous_rate,
    viscous_tensor,
)

__all__ = [
    "body_load_energy",
    "MATERIALS",
    "PRESETS",
    "VISCOUS_MODELS",
    "Branch",
    "backward_euler_residual",
    "branch_energy",
    "dissipation",
    "viscoelastic_energy_density",
    "viscoelastic_stress",
    "viscous_components",
    "viscous_rate",
    "viscous_tensor",
    "deformation_gradient",
    "electrical_gibbs",
    "gent",
    "gibbs_energy",
    "heaviside",
    "in_plane",
    "material_tangent",
    "mechanical_energy",
    "mooney_rivlin",
    "neo_hookean",
    "nominal_stress",
    "total_energy_density",
]
