"""Actuators: how ``N`` control signals become a force field ``Phi`` on the grid.

* :mod:`~stso_jax.actuation.footprints` — the actuation interface, linear footprint actuation
  ``Phi = m(x)^T u`` (Gaussian and indicator footprints, periodic wrap), the Gram matrix and
  projections behind the Girsanov terms, and the declaration of learnable parameters;
* :mod:`~stso_jax.actuation.hydrostat` — the soft limb's muscular-hydrostat actuation, a
  nonlinear, state-dependent force.
"""

from stso_jax.actuation.footprints import (
    AbstractActuation,
    ActuatorParameter,
    FootprintActuation,
    GaussianActuation,
    IndicatorActuation,
    Params,
    energy_gram,
    footprint_offsets,
    gram_matrix,
    project,
)
from stso_jax.actuation.hydrostat import HydrostatActuation

__all__ = [
    "AbstractActuation",
    "ActuatorParameter",
    "FootprintActuation",
    "GaussianActuation",
    "HydrostatActuation",
    "IndicatorActuation",
    "Params",
    "energy_gram",
    "footprint_offsets",
    "gram_matrix",
    "project",
]
