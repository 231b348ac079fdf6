"""SPDEs: one equation per module, all on the shared :class:`AbstractSPDE` shell."""

from stso_jax.spde.base import SCHEMES, AbstractSPDE, SemilinearSPDE
from stso_jax.spde.burgers import BurgersEquation
from stso_jax.spde.euler_bernoulli import EulerBernoulliBeam
from stso_jax.spde.heat import HeatEquation
from stso_jax.spde.initial import RandomSineField
from stso_jax.spde.nagumo import NagumoEquation
from stso_jax.spde.soft_limb import SoftLimb, limb_grid

__all__ = [
    "SCHEMES",
    "AbstractSPDE",
    "BurgersEquation",
    "EulerBernoulliBeam",
    "HeatEquation",
    "NagumoEquation",
    "RandomSineField",
    "SemilinearSPDE",
    "SoftLimb",
    "limb_grid",
]
