"""mixfs_torch: MixFS dynamics models inside linear Dyna-MG, every run a slice of one tensor.

Importing the package registers the ``mixfs.range`` config resolver and the config schemas.
"""

from mixfs_torch import config as _config  # noqa: F401  (registers the resolver)
from mixfs_torch import schema as _schema  # noqa: F401  (registers the config schemas)
from mixfs_torch.features import NGnet
from mixfs_torch.models import (
    DynamicsModel,
    MixFS,
    RewardModel,
    SimpleDynamics,
    Transition,
    UpdateRule,
)

__all__ = ["DynamicsModel", "MixFS", "NGnet", "RewardModel", "SimpleDynamics", "Transition",
           "UpdateRule"]
__version__ = "0.1.0"
