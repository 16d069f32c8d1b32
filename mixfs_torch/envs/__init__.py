"""The tasks: the 2-D navigation maze (SPEC 3), registered with Gymnasium on import.

``gymnasium.make("mixfs_torch/Maze2D-v0", map="open")`` builds a ``Maze2DEnv``. The env
truncates itself after ``max_steps`` actions and is checked by the tests, so it is registered
without a ``TimeLimit``, the passive env checker or the order-enforcing wrapper: ``make`` returns
the env itself (``make(..., disable_env_checker=False)`` adds the checker back).
"""

import gymnasium

from mixfs_torch.envs.maze2d import DIRECTIONS, MAPS, BatchedMaze2D, Maze2DEnv, Maze2DTask

MAZE2D_ID = "mixfs_torch/Maze2D-v0"

if MAZE2D_ID not in gymnasium.registry:  # registering twice would warn
    gymnasium.register(
        id=MAZE2D_ID,
        entry_point="mixfs_torch.envs.maze2d:Maze2DEnv",
        order_enforce=False,
        disable_env_checker=True,
    )

__all__ = ["DIRECTIONS", "MAPS", "MAZE2D_ID", "BatchedMaze2D", "Maze2DEnv", "Maze2DTask"]
