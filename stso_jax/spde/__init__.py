"""SPDEs: one equation per module, all on the shared :class:`AbstractSPDE` shell."""

from stso_jax.spde.base import SCHEMES, AbstractSPDE, SemilinearSPDE
from stso_jax.spde.heat import HeatEquation

__all__ = ["SCHEMES", "AbstractSPDE", "HeatEquation", "SemilinearSPDE"]
