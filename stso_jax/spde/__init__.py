"""SPDEs: one equation per module, all on the shared :class:`AbstractSPDE` shell."""

from stso_jax.spde.allen_cahn import AllenCahnEquation
from stso_jax.spde.base import SCHEMES, AbstractSPDE, SemilinearSPDE
from stso_jax.spde.burgers import BurgersEquation
from stso_jax.spde.cahn_hilliard import CahnHilliardEquation
from stso_jax.spde.convection_diffusion_reaction import ConvectionDiffusionReaction
from stso_jax.spde.euler_bernoulli import EulerBernoulliBeam
from stso_jax.spde.fisher_kpp import FisherKPPEquation
from stso_jax.spde.heat import HeatEquation
from stso_jax.spde.initial import RandomSineField, StateBank, UniformMixture
from stso_jax.spde.kuramoto_sivashinsky import KuramotoSivashinsky, attractor_states
from stso_jax.spde.nagumo import NagumoEquation
from stso_jax.spde.soft_limb import SoftLimb, limb_grid

__all__ = [
    "SCHEMES",
    "AbstractSPDE",
    "AllenCahnEquation",
    "BurgersEquation",
    "CahnHilliardEquation",
    "ConvectionDiffusionReaction",
    "EulerBernoulliBeam",
    "FisherKPPEquation",
    "HeatEquation",
    "KuramotoSivashinsky",
    "NagumoEquation",
    "RandomSineField",
    "SemilinearSPDE",
    "SoftLimb",
    "StateBank",
    "UniformMixture",
    "attractor_states",
    "limb_grid",
]
