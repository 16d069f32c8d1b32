"""The tasks: the 2-D navigation maze (SPEC 3), registered with Gymnasium on import.

``import mixfs_torch`` registers ``mixfs_torch/Maze2D-v0``, so that
``gymnasium.make("mixfs_torch/Maze2D-v0", map="open")`` builds a ``Maze2DEnv``. The env
truncates itself after ``max_steps`` actions and is checked by the tests, so it is registered
without a ``TimeLimit``, the passive env checker or the order-enforcing wrapper: ``make`` returns
the env itself (``make(..., disable_env_checker=False)`` adds the checker back).

Registering needs Gymnasium only; the classes load torch when first used.
"""

import gymnasium

from mixfs_torch.envs.maps import MAPS

MAZE2D_ID = "mixfs_torch/Maze2D-v0"

if MAZE2D_ID not in gymnasium.registry:  # registering twice would warn
    gymnasium.register(
        id=MAZE2D_ID,
        entry_point="mixfs_torch.envs.maze2d:Maze2DEnv",
        order_enforce=False,
        disable_env_checker=True,
    )

__all__ = ["DIRECTIONS", "MAPS", "MAZE2D_ID", "BatchedMaze2D", "Maze2DEnv", "Maze2DTask"]


def __getattr__(name: str):
    if name in __all__:
        from mixfs_torch.envs import maze2d

        return getattr(maze2d, name)
    raise AttributeError(f"module 'mixfs_torch.envs' has no attribute {name!r}")
