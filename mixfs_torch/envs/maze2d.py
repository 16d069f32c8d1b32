"""The 2-D robot navigation task of the paper's section 5.1, in two forms.

``Maze2DEnv`` is the Gymnasium environment of one robot, registered as ``mixfs_torch/Maze2D-v0``;
it is the reference. ``BatchedMaze2D`` moves ``R`` robots at once in torch, one per independent
run, and agrees with ``Maze2DEnv`` step for step. Both take their constants from ``Maze2DTask``.

The rule: an action is ``n_substeps`` sub-steps of length ``substep`` along the action's
direction. A sub-step whose segment ``x -> x + dx`` touches a wall (closed segments: touching and
collinear overlap count) slides instead: ``dx`` becomes its projection on the first such wall's
direction, and if that projected segment touches any wall the sub-step does not move. After every
sub-step, a robot outside ``[-bound, bound]^2`` or inside the closed goal disc ends the episode;
the sub-steps left in that action are not executed.

``Maze2DEnv(render_mode="rgb_array")`` draws the maze with NumPy alone (``render``), to look at a
maze before training on it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from mixfs_torch.choices import MAPS
from mixfs_torch.kernels.twins import has_twin
from mixfs_torch.rules import BadValue, check_args, integer

#: Unit directions of the actions, in the paper's order: up, left, down, right.
DIRECTIONS: tuple[tuple[float, float], ...] = ((0.0, 1.0), (-1.0, 0.0), (0.0, -1.0), (1.0, 0.0))

# A wall, precomputed: a = (ax, ay), b = (bx, by), w = b - a, |w|^2, then its box.
Wall = tuple[float, float, float, float, float, float, float, float, float, float, float]

#: The colours of ``Maze2DEnv.render`` (RGB), those of the README's maze figures.
RENDER_COLOURS: dict[str, tuple[int, int, int]] = {
    "outside": (255, 255, 255),  # the margin around the area
    "background": (235, 235, 235),  # the area [-bound, bound]^2
    "border": (0, 0, 0),
    "wall": (0, 0, 0),
    "goal": (255, 215, 0),  # matplotlib's "gold"
    "goal_edge": (51, 51, 51),
    "start": (255, 255, 255),
    "start_edge": (0, 0, 0),
    "robot": (214, 39, 40),  # matplotlib's "tab:red"
}

# The sizes of what render() draws, as fractions of the image's side (400 px: margin 10 px, walls
# 8 px thick, the border 2.4 px, the goal's edge 2 px, the start a dot of radius 7.2 px with a
# 2 px edge, the robot a dot of radius 11.2 px).
_MARGIN, _WALL, _BORDER, _GOAL_EDGE = 1 / 40, 0.02, 0.006, 0.005
_START, _START_EDGE, _ROBOT = 0.018, 0.005, 0.028


def _blend(image: np.ndarray, sd: np.ndarray, colour: tuple[int, int, int]) -> None:
    """Paint ``colour`` over ``image [h, w, 3]`` by a shape's signed distance ``sd [h, w]`` (in
    pixels, negative inside): a pixel takes the share ``0.5 - sd`` clipped to ``[0, 1]``, so a
    pixel whose centre is half a pixel inside is painted over and the edges are anti-aliased."""
    alpha = np.clip(0.5 - sd, 0.0, 1.0)[..., None]
    image *= 1.0 - alpha
    image += alpha * np.asarray(colour, dtype=image.dtype)


def _segment_distance(px: np.ndarray, py: np.ndarray, a: tuple[float, float],
                      b: tuple[float, float]) -> np.ndarray:
    """Distance of the points ``(px, py)`` to the segment ``a -> b``."""
    wx, wy = b[0] - a[0], b[1] - a[1]
    ww = wx * wx + wy * wy
    k = np.clip(((px - a[0]) * wx + (py - a[1]) * wy) / ww, 0.0, 1.0) if ww > 0 else 0.0
    return np.hypot(px - a[0] - k * wx, py - a[1] - k * wy)


def _touches(x: float, y: float, dx: float, dy: float, wall: Wall) -> bool:
    """Whether the closed segment ``(x, y) -> (x + dx, y + dy)`` meets the closed wall."""
    ax, ay, bx, by, wx, wy, _, x_lo, x_hi, y_lo, y_hi = wall
    qx, qy = x + dx, y + dy
    # The move's ends strictly on one side of the wall's line, or the wall's ends strictly on one
    # side of the move's line: apart. (BatchedMaze2D computes these four numbers the same way.)
    if (wx * (y - ay) - wy * (x - ax)) * (wx * (qy - ay) - wy * (qx - ax)) > 0:
        return False
    if (dx * (ay - y) - dy * (ax - x)) * (dx * (by - y) - dy * (bx - x)) > 0:
        return False
    # Both tests pass for crossing segments and for collinear ones; the boxes tell the latter.
    return (
        (x <= x_hi or qx <= x_hi)
        and (x >= x_lo or qx >= x_lo)
        and (y <= y_hi or qy <= y_hi)
        and (y >= y_lo or qy >= y_lo)
    )


class Maze2DTask:
    """The task's constants and its scalar sub-step rule (paper section 5.1).

    Both environments hold one as ``task``; ``act`` is the reference physics. The defaults are
    the paper's: the area ``[-1, 1]^2``, start ``(-0.8, 0.1)``, the goal disc of radius 0.15 around
    ``(0.75, 0.0)``, 10 sub-steps of 0.03 per action, rewards +1 (goal), -0.5 (outside), -0.003
    per action, and truncation after 100 actions.

    Args:
        map: a name in ``MAPS`` (``"wall"`` or ``"open"``).
        walls: segments ``[x1, y1, x2, y2]`` that replace the map's walls (``[]``: none).
    """

    def __init__(
        self,
        *,
        map: str = "wall",
        walls: Sequence[Sequence[float]] | None = None,
        start: Sequence[float] = (-0.8, 0.1),
        goal: Sequence[float] = (0.75, 0.0),
        goal_radius: float = 0.15,
        substep: float = 0.03,
        n_substeps: int = 10,
        max_steps: int = 100,
        goal_reward: float = 1.0,
        out_reward: float = -0.5,
        action_cost: float = -0.003,
        bound: float = 1.0,
    ) -> None:
        from mixfs_torch.schema import Maze2DConfig  # the rule of every argument

        check_args(Maze2DConfig, map=map, walls=walls, start=start, goal=goal,
                   goal_radius=goal_radius, substep=substep, n_substeps=n_substeps,
                   max_steps=max_steps, goal_reward=goal_reward, out_reward=out_reward,
                   action_cost=action_cost, bound=bound)
        self.map = map
        self.walls = tuple(tuple(float(c) for c in w) for w in (MAPS[map] if walls is None
                                                                 else walls))
        self.bound = float(bound)
        self.start = (float(start[0]), float(start[1]))
        self.goal = (float(goal[0]), float(goal[1]))
        self.goal_radius = float(goal_radius)
        self.substep = float(substep)
        self.n_substeps = int(n_substeps)
        self.max_steps = int(max_steps)
        self.goal_reward = float(goal_reward)
        self.out_reward = float(out_reward)
        self.action_cost = float(action_cost)

        #: one sub-step's displacement per action, ``[4][2]``
        self.moves = tuple((ux * self.substep, uy * self.substep) for ux, uy in DIRECTIONS)
        self._goal_r2 = self.goal_radius * self.goal_radius
        self._segments: tuple[Wall, ...] = tuple(
            (ax, ay, bx, by, bx - ax, by - ay, (bx - ax) * (bx - ax) + (by - ay) * (by - ay),
             min(ax, bx), max(ax, bx), min(ay, by), max(ay, by))
            for ax, ay, bx, by in self.walls
        )

    def __repr__(self) -> str:
        return f"Maze2DTask(map={self.map!r}, walls={[list(w) for w in self.walls]})"

    def settings(self) -> dict[str, Any]:
        """Everything that defines the task, as plain values (``metrics.json``'s ``task``)."""
        return {"map": self.map, "walls": [list(w) for w in self.walls],
                "start": list(self.start), "goal": list(self.goal),
                "goal_radius": self.goal_radius, "bound": self.bound, "substep": self.substep,
                "n_substeps": self.n_substeps, "max_steps": self.max_steps,
                "goal_reward": self.goal_reward, "out_reward": self.out_reward,
                "action_cost": self.action_cost}

    def act(self, x: float, y: float, action: int) -> tuple[float, float, float, bool]:
        """One action from ``(x, y)``: returns ``(x', y', reward, terminated)``."""
        dx, dy = self.moves[action]
        gx, gy = self.goal
        bound, goal_r2 = self.bound, self._goal_r2
        reward = self.action_cost
        for _ in range(self.n_substeps):
            mx, my = self._slide(x, y, dx, dy)
            x, y = x + mx, y + my
            if abs(x) > bound or abs(y) > bound:
                return x, y, reward + self.out_reward, True
            if (x - gx) * (x - gx) + (y - gy) * (y - gy) <= goal_r2:
                return x, y, reward + self.goal_reward, True
            if mx == 0.0 and my == 0.0:
                break  # stuck: every later sub-step would start here and stay here
        return x, y, reward, False

    def _slide(self, x: float, y: float, dx: float, dy: float) -> tuple[float, float]:
        """The displacement of one sub-step from ``(x, y)`` that wants to move by ``(dx, dy)``."""
        walls = self._segments
        for wall in walls:
            if _touches(x, y, dx, dy, wall):
                wx, wy, ww = wall[4:7]
                k = (dx * wx + dy * wy) / ww
                sx, sy = k * wx, k * wy
                # One projection only: a slide that touches any wall (this one too) is no move.
                for other in walls:
                    if _touches(x, y, sx, sy, other):
                        return 0.0, 0.0
                return sx, sy
        return dx, dy


class Maze2DEnv(gym.Env[np.ndarray, np.int64]):
    """The navigation task as a Gymnasium environment (paper section 5.1).

    Observations are the position ``[2]`` as float32 in ``[-(bound + substep), bound + substep]``
    (the area padded by one sub-step: an episode ends at the first sub-step outside). The position
    itself is kept in float64 (``position``). Actions: 0 up, 1 left, 2 down, 3 right. An episode
    *terminates* on leaving the area (-0.5) or entering the goal (+1); each action costs -0.003;
    after ``max_steps`` actions it is *truncated* (the env does this itself, so it is registered
    without a ``TimeLimit``). The env is deterministic; ``reset(seed=...)`` only seeds
    ``np_random``. Keywords as in ``Maze2DTask``.

    ``render_mode="rgb_array"`` makes ``render()`` return the maze as an image (see ``render``);
    ``render_size`` is its side in pixels. The default ``None`` renders nothing.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self, *, render_mode: str | None = None, render_size: int = 400, **task: Any
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            allowed = ", ".join(repr(m) for m in self.metadata["render_modes"])
            raise BadValue("render_mode", render_mode, f"None (no rendering) or {allowed}")
        integer(32).check("render_size", render_size)
        self.render_mode = render_mode
        self.render_size = int(render_size)
        self._canvas: np.ndarray | None = None  # the maze without the robot and the start
        self.task = Maze2DTask(**task)
        pad = self.task.bound + self.task.substep
        self.observation_space = gym.spaces.Box(-pad, pad, shape=(2,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(len(DIRECTIONS))
        self._position: np.ndarray | None = None
        self._t = 0

    @property
    def position(self) -> np.ndarray:
        """The robot's position ``[2]`` in float64 (a copy)."""
        if self._position is None:
            raise RuntimeError("call reset() first")
        return self._position.copy()

    @property
    def t(self) -> int:
        """Actions taken in the current episode."""
        return self._t

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._position = np.array(self.task.start, dtype=np.float64)
        self._t = 0
        return self._position.astype(np.float32), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._position is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            raise ValueError(f"action must be one of 0, 1, 2, 3, got {action!r}")
        x, y, reward, terminated = self.task.act(
            float(self._position[0]), float(self._position[1]), int(action)
        )
        self._position = np.array((x, y), dtype=np.float64)
        self._t += 1
        truncated = not terminated and self._t >= self.task.max_steps
        return self._position.astype(np.float32), reward, terminated, truncated, {}

    def pixel(self, x: float, y: float) -> tuple[float, float]:
        """Where the point ``(x, y)`` lies in ``render()``'s image: ``(column, row)`` in pixels,
        ``(0, 0)`` the top left corner of the image; the pixel ``[row, column]`` holding the point
        is ``(floor(row), floor(column))``. The area ``[-bound, bound]^2`` spans the image less a
        margin of ``render_size / 40`` pixels (rounded) on each side, with ``x2 = +bound`` on top.
        """
        size, bound = self.render_size, self.task.bound
        margin = round(_MARGIN * size)
        scale = (size - 2 * margin) / (2 * bound)
        return margin + (x + bound) * scale, margin + (bound - y) * scale

    def render(self) -> np.ndarray | None:
        """The maze as an image ``[render_size, render_size, 3]`` of ``np.uint8`` (``rgb_array``).

        The area ``[-bound, bound]^2`` on a light grey, with a black border and a white margin
        around it; every wall a thick black line; the goal disc gold with a dark edge; the robot's
        position a red dot; the start a white dot with a black edge, drawn last, so that the robot
        at the start is a red ring around it. Before ``reset()`` the robot is at the start.
        Colours: ``RENDER_COLOURS``; positions: ``pixel``. Drawn by each pixel's distance to
        each shape (edges anti-aliased), with NumPy alone. Without a render mode: a warning and
        ``None``, as Gymnasium's own environments do.
        """
        if self.render_mode is None:
            gym.logger.warn(
                "render() was called without a render mode: make the env with "
                'render_mode="rgb_array", e.g. gymnasium.make("mixfs_torch/Maze2D-v0", '
                'render_mode="rgb_array")'
            )
            return None
        if self._canvas is None:
            self._canvas = self._draw_maze()
        image = self._canvas.copy()
        task, size = self.task, self.render_size
        x, y = task.start if self._position is None else self._position
        self._disc(image, *self.pixel(float(x), float(y)), _ROBOT * size, RENDER_COLOURS["robot"])
        start = self.pixel(*task.start)
        self._disc(image, *start, _START * size, RENDER_COLOURS["start_edge"])
        self._disc(image, *start, (_START - _START_EDGE) * size, RENDER_COLOURS["start"])
        return np.rint(image).astype(np.uint8)

    def _draw_maze(self) -> np.ndarray:
        """The still part of ``render()``'s image, in float32: the area, the goal, the walls."""
        task, size = self.task, self.render_size
        colours = RENDER_COLOURS
        image = np.empty((size, size, 3), dtype=np.float32)
        image[:] = colours["outside"]
        centres = np.arange(size, dtype=np.float64) + 0.5
        px, py = np.meshgrid(centres, centres)  # [row, column] each

        # The area: a box's signed distance, then its outline as a line.
        low, _ = self.pixel(-task.bound, task.bound)
        high, _ = self.pixel(task.bound, -task.bound)
        half, mid = (high - low) / 2, (high + low) / 2
        qx, qy = np.abs(px - mid) - half, np.abs(py - mid) - half
        box = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0)) + np.minimum(np.maximum(qx, qy), 0)
        _blend(image, box, colours["background"])

        gx, gy = self.pixel(*task.goal)
        radius = task.goal_radius * (high - low) / (2 * task.bound)
        to_goal = np.hypot(px - gx, py - gy)
        _blend(image, to_goal - radius, colours["goal"])
        _blend(image, np.abs(to_goal - radius) - _GOAL_EDGE * size / 2, colours["goal_edge"])

        for x1, y1, x2, y2 in task.walls:
            d = _segment_distance(px, py, self.pixel(x1, y1), self.pixel(x2, y2))
            _blend(image, d - _WALL * size / 2, colours["wall"])
        _blend(image, np.abs(box) - _BORDER * size / 2, colours["border"])
        return image

    @staticmethod
    def _disc(image: np.ndarray, cx: float, cy: float, radius: float,
              colour: tuple[int, int, int]) -> None:
        """Paint a disc of ``radius`` pixels around ``(cx, cy)`` (column, row) onto ``image``."""
        size = image.shape[0]
        r0, r1 = max(int(cy - radius) - 1, 0), min(int(cy + radius) + 2, size)
        c0, c1 = max(int(cx - radius) - 1, 0), min(int(cx + radius) + 2, size)
        if r0 >= r1 or c0 >= c1:
            return  # off the image
        rows = np.arange(r0, r1, dtype=np.float64)[:, None] + 0.5
        cols = np.arange(c0, c1, dtype=np.float64)[None, :] + 0.5
        _blend(image[r0:r1, c0:c1], np.hypot(cols - cx, rows - cy) - radius, colour)


@has_twin
class BatchedMaze2D:
    """``R`` robots of ``Maze2DEnv`` moved at once in torch, one per run.

    State: ``position [R, 2]`` and ``t [R]`` (actions taken in the current episode). A robot whose
    episode ended stays at its final position until ``reset`` sends it back to the start. With the
    default float64 it gives ``Maze2DEnv``'s positions, rewards and flags.

    How a step is computed: every robot's ``n_substeps`` positions are found at once by a
    cumulative sum, which performs the reference's sequential additions, and the first sub-step
    outside or in the goal ends the action. That is exact for every robot whose whole move
    touches no wall, since each sub-step's segment lies on it. The few robots whose move does touch
    a wall are then redone one by one by ``Maze2DTask.act``, the reference's own code (in float64
    whatever ``dtype`` is): for a handful of robots that is far cheaper than a batched loop of ten
    sub-steps of some forty small tensor ops each. Finding them costs one host sync per step on a
    map with walls.

    Args:
        runs: ``R``.
        seed, first_run: the protocol's (``envs.base``); the maze has no randomness.
        dtype, device: of all tensors; ``action`` and masks must be on ``device``.
        **task: the keywords of ``Maze2DTask`` (``map``, ``walls``, ``start``, ...).
    """

    name = "maze2d"
    n_actions = len(DIRECTIONS)
    state_dim = 2
    fixed_start = True  # every episode starts at ``start`` (the protocol's optional hint)

    def __init__(
        self,
        runs: int,
        *,
        seed: int = 0,
        first_run: int = 0,
        dtype: torch.dtype = torch.float64,
        device: str | torch.device = "cpu",
        **task: Any,
    ) -> None:
        from mixfs_torch.schema import CommonConfig

        # the maze draws nothing at random: seed and first_run are the protocol's, unused here
        check_args(CommonConfig, runs=runs, seed=seed, first_run=first_run)
        self.task = Maze2DTask(**task)
        self.runs = runs
        self.dtype = dtype
        self.device = torch.device(device)
        n, like = self.task.n_substeps, {"dtype": dtype, "device": self.device}

        # Row 4 of the per-action tables is "stay", the action of inactive runs.
        moves = torch.tensor((*self.task.moves, (0.0, 0.0)), **like)  # [5, 2]
        self._substeps = moves.unsqueeze(1).expand(5, n, 2).contiguous()  # [5, n, 2]
        cost = self.task.action_cost
        self._cost = torch.tensor(cost, **like)
        self._cost_out = torch.tensor(cost + self.task.out_reward, **like)
        self._cost_goal = torch.tensor(cost + self.task.goal_reward, **like)
        self._zero = torch.tensor(0.0, **like)
        #: the box the features cover, ``[D]`` each: the area ``[-bound, bound]^2``
        self.low = torch.full((2,), -self.task.bound, **like)
        self.high = torch.full((2,), self.task.bound, **like)
        self._start = torch.tensor(self.task.start, **like)
        self._goal = torch.tensor(self.task.goal, **like)
        self._goal_r2 = self.task.goal_radius * self.task.goal_radius
        self._arange = torch.arange(runs, device=self.device)

        self.walls = torch.tensor(self.task.walls, **like).reshape(-1, 4)  # [W, 4]
        n_walls = self.walls.shape[0]
        a, b = self.walls[:, :2], self.walls[:, 2:]
        normal = torch.stack((a[:, 1] - b[:, 1], b[:, 0] - a[:, 0]), -1)  # [W, 2]: w turned +90 deg
        # The unit vector across each action's axis (up: x, left: y, ...; stay: any).
        across = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [0.0, 1.0], [0.0, 1.0]], **like)
        # The wall test of step() forms _touches' four signed numbers for the whole move as
        # (path point - wall point) . vector, laid out [pair, member, W, 2]: pair 0 is the move's
        # start and end against the wall's line (vector: its normal), pair 1 the wall's two ends
        # against the move's line (vector: across; for an axis-aligned move that is all it takes).
        self._path_rows = torch.tensor([0, n, 0, 0], device=self.device)  # [pair, member]
        self._wall_points = torch.stack((torch.stack((a, a)), torch.stack((a, b))))  # [2, 2, W, 2]
        line = normal.expand(5, 2, n_walls, 2)
        ends = across.view(5, 1, 1, 2).expand(5, 2, n_walls, 2)
        self._normals = torch.stack((line, ends), 1).contiguous()  # [5, 2, 2, W, 2]

        #: run-steps whose move touched a wall and were redone by ``Maze2DTask.act`` (torch path)
        self.sequential_steps = 0
        #: the compiled twin of step, in float64 on the CPU (``mixfs_torch.kernels``): every
        #: robot by ``Maze2DTask.act``'s arithmetic, which gives this step's results bit for bit
        self.kernels = None
        t = self.task
        self._wall_table = torch.tensor(t._segments, dtype=torch.float64).reshape(-1, 11)
        self._task_table = torch.tensor([c for move in t.moves for c in move]
                                        + [*t.goal, t._goal_r2, t.bound, t.action_cost,
                                           t.out_reward, t.goal_reward], dtype=torch.float64)
        self._everyone = torch.ones(runs, dtype=torch.bool, device=self.device)
        self.position = self._start.expand(runs, 2).clone()
        self.t = torch.zeros(runs, dtype=torch.long, device=self.device)

    def settings(self) -> dict[str, Any]:
        """The task's name and settings, as plain values (``metrics.json``'s ``task``)."""
        return {"env": self.name, **self.task.settings()}

    def reset(self, done: torch.Tensor | None = None) -> torch.Tensor:
        """Send the runs in ``done [R]`` (all if ``None``) back to the start; returns ``[R, 2]``."""
        mask = done
        if mask is None:
            self.position = self._start.expand(self.runs, 2).clone()
            self.t = torch.zeros_like(self.t)
        else:
            self.position = torch.where(mask.unsqueeze(1), self._start, self.position)
            self.t = torch.where(mask, 0, self.t)
        return self.position

    def step(
        self, action: torch.Tensor, active: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """One action per run: ``action [R]`` long; the runs off in ``active [R]`` stay put.

        Returns ``position [R, 2]``, ``reward [R]``, ``terminated [R]`` and ``truncated [R]``
        (bool); inactive runs get reward 0 and false flags, and their ``t`` does not advance.
        The returned tensors are new each step; do not modify ``position`` in place.
        """
        if action.shape != (self.runs,):
            raise ValueError(f"action must be [R] = [{self.runs}], got {list(action.shape)}")
        n, task = self.task.n_substeps, self.task
        if self.kernels is not None and self.dtype is torch.float64 and \
                self.device.type == "cpu":
            position, reward, terminated, truncated = self.kernels.maze_step(
                self.position, self.t, action, self._everyone if active is None else active,
                self._wall_table, self._task_table, n, task.max_steps)
            self.position = position
            return position, reward, terminated, truncated
        if active is not None:
            action = torch.where(active, action, 4)

        # path[:, k] is the position after k sub-steps if no wall is in the way: [R, n + 1, 2].
        path = torch.cat((self.position.unsqueeze(1), self._substeps.index_select(0, action)),
                         1).cumsum(1)
        moved = path[:, 1:]
        off = moved - self._goal
        outside = (moved.abs() > task.bound).any(-1)  # [R, n]
        ended = outside | ((off * off).sum(-1) <= self._goal_r2)
        if active is not None:
            ended &= active.unsqueeze(1)
        terminated = ended.any(1)
        # argmax gives the first maximum (documented). Not ended.max(1): on bool it starts the
        # thread pool even for a [25, 10] tensor, milliseconds on a busy 2-core CPU.
        k = ended.byte().argmax(1)
        # Outside wins over the goal in the same sub-step, as in Maze2DTask.act.
        reward = torch.where(
            terminated,
            torch.where(outside.gather(1, k.unsqueeze(1)).squeeze(1), self._cost_out,
                        self._cost_goal),
            self._cost if active is None else torch.where(active, self._cost, self._zero),
        )
        last = torch.where(terminated, k + 1, n).view(-1, 1, 1).expand(-1, 1, 2)
        position = path.gather(1, last).squeeze(1)

        if self.walls.shape[0]:
            # _touches for the whole move. If it is clear, so is every sub-step, bit for bit:
            # along an axis-aligned move each of the four numbers is, in floats too, a monotone
            # function of the moving coordinate, so none changes sign between start and end.
            side = ((path.index_select(1, self._path_rows).view(-1, 2, 2, 1, 2) - self._wall_points)
                    * self._normals.index_select(0, action))
            # [R, 2, 2, W] -> [R, 2, W]: a product <= 0 means the pair is not apart.
            touching = (side.sum(-1).prod(2) <= 0).all(1).any(1)
            if active is not None:
                touching &= active
            (rows,) = touching.nonzero(as_tuple=True)  # the step's one host sync
            if len(rows):
                self._redo(rows, action, position, reward, terminated)

        self.t = self.t + (1 if active is None else active)
        truncated = (self.t >= task.max_steps) & ~terminated
        if active is not None:
            truncated &= active
        self.position = position
        return position, reward, terminated, truncated

    def step_from(self, x: torch.Tensor, action: torch.Tensor
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One action from any states, the task's own state untouched (the protocol's optional
        ``step_from``): ``x [R, N, D]``, ``action [R, N]`` (long) -> ``x_next [R, N, D]``,
        ``reward [R, N]`` and ``terminated [R, N]``.

        The maze has no noise: this is the one outcome. It is ``step`` itself, of a robot of its
        own per state (a ``BatchedMaze2D`` of ``R N`` runs on the torch path, started at
        ``x`` with no action taken), so it gives ``Maze2DTask.act``'s positions, rewards and
        flags, and truncation, which ``max_steps`` decides from an episode's count, never.
        """
        if x.shape[:-1] != action.shape or x.shape[-1] != 2:
            raise ValueError(f"x must be [R, N, 2] and action [R, N], got {list(x.shape)} and "
                             f"{list(action.shape)}")
        settings = self.task.settings()
        robots = BatchedMaze2D(action.numel(), dtype=self.dtype, device=self.device,
                               **settings)
        robots.kernels = self.kernels  # the same results on either path, the compiled faster
        robots.position = x.reshape(-1, 2).to(dtype=self.dtype, device=self.device).clone()
        position, reward, terminated, _ = robots.step(action.reshape(-1).to(self.device))
        return (position.view(x.shape), reward.view(action.shape),
                terminated.view(action.shape))

    def _redo(
        self,
        rows: torch.Tensor,
        action: torch.Tensor,
        position: torch.Tensor,
        reward: torch.Tensor,
        terminated: torch.Tensor,
    ) -> None:
        """Overwrite ``rows`` of the step's results by ``Maze2DTask.act``, sub-step by sub-step."""
        starts, actions = self.position.tolist(), action.tolist()
        done = [self.task.act(*starts[r], actions[r]) for r in rows.tolist()]
        self.sequential_steps += len(done)
        x, y, r, e = zip(*done, strict=True)
        like = {"dtype": self.dtype, "device": self.device}
        position[rows] = torch.tensor((x, y), **like).T
        reward[rows] = torch.tensor(r, **like)
        terminated[rows] = torch.tensor(e, device=self.device)

    def state_dict(self) -> dict[str, torch.Tensor]:
        """``position [R, 2]`` and ``t [R]``, for checkpoints."""
        return {"position": self.position.clone(), "t": self.t.clone()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        position, t = state["position"], state["t"]
        if tuple(position.shape) != (self.runs, 2) or tuple(t.shape) != (self.runs,):
            raise ValueError(
                f"state must hold position [{self.runs}, 2] and t [{self.runs}], got "
                f"{list(position.shape)} and {list(t.shape)}"
            )
        self.position = position.to(dtype=self.dtype, device=self.device).clone()
        self.t = t.to(dtype=torch.long, device=self.device).clone()
