"""The tasks: the batched task protocol (``base``), the 2-D maze (the paper's section 5.1),
Mountain Car (a twin of ``MountainCar-v0``) and the bridge to any Gymnasium env. The maze is
registered with Gymnasium on import.

``import mixfs_torch`` registers ``mixfs_torch/Maze2D-v0``, so that
``gymnasium.make("mixfs_torch/Maze2D-v0", map="open")`` builds a ``Maze2DEnv``. The env
truncates itself after ``max_steps`` actions and is checked by the tests, so it is registered
without a ``TimeLimit``, the passive env checker or the order-enforcing wrapper: ``make`` returns
the env itself (``make(..., disable_env_checker=False)`` adds the checker back).

Registering needs Gymnasium only; the classes load torch when first used.
"""

import gymnasium

from mixfs_torch.choices import MAPS

MAZE2D_ID = "mixfs_torch/Maze2D-v0"

if MAZE2D_ID not in gymnasium.registry:  # registering twice would warn
    gymnasium.register(
        id=MAZE2D_ID,
        entry_point="mixfs_torch.envs.maze2d:Maze2DEnv",
        order_enforce=False,
        disable_env_checker=True,
    )

#: where each public name lives (loaded on first use)
_MODULES = {"DIRECTIONS": "maze2d", "BatchedMaze2D": "maze2d", "Maze2DEnv": "maze2d",
            "Maze2DTask": "maze2d", "BatchedMountainCar": "mountain_car",
            "GymBridge": "gym_bridge", "BatchedTask": "base", "TASK_STREAM": "base"}
__all__ = ["MAPS", "MAZE2D_ID", *_MODULES]


def __getattr__(name: str):
    if name in _MODULES:
        import importlib

        return getattr(importlib.import_module(f"mixfs_torch.envs.{_MODULES[name]}"), name)
    raise AttributeError(f"module 'mixfs_torch.envs' has no attribute {name!r}")
