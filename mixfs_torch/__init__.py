"""mixfs_torch: MixFS dynamics models inside linear Dyna-MG, every run a slice of one tensor.

Importing the package registers the maze with Gymnasium (``gymnasium.make(
"mixfs_torch/Maze2D-v0")``), the ``mixfs.range`` and ``mixfs.groups`` config resolvers and
the config schemas; it imports torch only when one of its classes is first used, so that the
process that launches a sweep's jobs starts fast.
"""

from mixfs_torch import cli as _cli  # noqa: F401  (registers --help's resolver)
from mixfs_torch import config as _config  # noqa: F401  (registers the resolver)
from mixfs_torch import envs as _envs  # noqa: F401  (registers mixfs_torch/Maze2D-v0)
from mixfs_torch import schema as _schema  # noqa: F401  (registers the config schemas)

__all__ = ["DynamicsModel", "MixFS", "NGnet", "RewardModel", "SimpleDynamics", "Transition",
           "UpdateRule"]
__version__ = "0.1.0"


def __getattr__(name: str):
    # the classes load torch on first use, not on import: a sweep's launching process composes
    # configs only, and starts without torch
    if name == "NGnet":
        from mixfs_torch.features import NGnet

        return NGnet
    if name in __all__:
        from mixfs_torch import models

        return getattr(models, name)
    raise AttributeError(f"module 'mixfs_torch' has no attribute {name!r}")
