"""What a job and the analysis both draw: one run's value panel and error panel, computed, and
their pictures, drawn with NumPy and Pillow.

A panel (``ValuePanel``) is a map over two axes of a task's state (``grid_states``) with, for a
value panel, the greedy path from the task's start (``greedy_trajectory``). A picture of a panel
(``picture``) is what a job writes to TensorBoard and the model-error verb writes as a PNG;
the analysis' figures paint the same panels with matplotlib (``analysis.navigation``). This module
imports neither the jobs nor the analysis, and never matplotlib: the jobs' pictures come without
the ``plot`` extra, so the colour table is viridis written out (``VIRIDIS``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

GRID = 101  # states per axis of a panel's map, as in the README's figures
MAX_PATH = 10_000  # actions; the environment truncates long before, this only guards the loop
MOUNTAIN_CAR_START = (-0.5, 0.0)  # (p, v) of the greedy trajectory: mid start range, at rest
# where Gymnasium's MountainCar-v0 lives: a gym task made from it is Mountain Car
GYM_MOUNTAIN_CAR = "gymnasium.envs.classic_control.mountain_car:MountainCarEnv"
VALUE_NAME = "max_a Q(x, a)"  # a value picture's colour bar
#: an error picture's colour bar: the mean over actions of a unit's column error, mixed by phi(x)
ERROR_NAME = "sum_i phi_i(x) mean_a |F_a e_i - phi(T(c_i, a))|"


@dataclass
class ValuePanel:
    """One run's panel: ``value [grid, grid]`` (row ``i`` at the ``i``-th value of the second
    axis, ``imshow(origin="lower")``'s order), the greedy path's states ``[T + 1, D]`` and actions
    ``[T]``, how it ended (``how``) and Mountain Car's goal position (``goal_line``). An error
    panel has no path (``states`` None) and its caption in ``how``."""

    value: np.ndarray
    states: np.ndarray | None
    how: str
    actions: np.ndarray | None = None
    goal_line: float | None = None


def colour_range(value: np.ndarray) -> tuple[float, float]:
    """The colour scale of one panel: reward sources lift an agent's values well above the
    others', so each panel has its own."""
    vmin, vmax = float(value.min()), float(value.max())
    if vmax - vmin < 1e-12:  # an untrained agent: a flat map still needs a colour range
        vmin, vmax = vmin - 0.5, vmax + 0.5
    return vmin, vmax


# --- the task -----------------------------------------------------------------------------------

def is_mountain_car(task: dict) -> bool:
    """Whether ``task`` (its ``settings()``) is Mountain Car: the batched twin, or Gymnasium's
    own through the bridge (an id whose entry point is ``MountainCarEnv``, whatever its kwargs)."""
    if task.get("env") == "mountain_car":
        return True
    if task.get("env") != "gym":
        return False
    import gymnasium

    try:
        return gymnasium.spec(str(task.get("id"))).entry_point == GYM_MOUNTAIN_CAR
    except (gymnasium.error.Error, ImportError, AttributeError):
        return False


def goal_line(task: dict) -> float | None:
    """Mountain Car's goal position (MountainCar-v0's ``goal_position``); None elsewhere."""
    if not is_mountain_car(task):
        return None
    from mixfs_torch.envs.mountain_car import GOAL_POSITION

    return GOAL_POSITION


def task_name(task: dict) -> str:
    """A task as titles name it: ``Mountain Car (action repeat 4)``, ``Acrobot-v1``."""
    env = task.get("env")
    name = ("the navigation task" if env == "maze2d" else "Mountain Car" if env == "mountain_car"
            else str(task.get("id")) if env == "gym" else str(env))
    repeat = task.get("action_repeat", 1)
    return name + (f" (action repeat {repeat})" if repeat != 1 else "")


def state_box(task: dict) -> tuple[np.ndarray, np.ndarray] | None:
    """``(low, high)`` of the task's state box (``[D]`` each): the maze's area, a box task's
    ``low`` and ``high``; None for a task whose settings give neither."""
    if task.get("env") == "maze2d":
        b = float(task.get("bound", 1.0))
        return np.array([-b, -b]), np.array([b, b])
    if task.get("low") is None or task.get("high") is None:
        return None
    return tuple(np.asarray(task[k], dtype=np.float64) for k in ("low", "high"))


def cannot_draw(task: dict[str, Any]) -> str | None:
    """Why a value picture cannot be drawn for ``task`` (its ``settings()``), or None where it
    can: a maze, or a ``mountain_car`` or ``gym`` task whose state box is 2-D."""
    env = task.get("env")
    if env == "maze2d":
        return None
    if env not in ("mountain_car", "gym"):
        return (f"the task is {env!r}; the value picture draws 'maze2d', 'mountain_car' and "
                "'gym' tasks")
    dims = len(task.get("low") or ())
    if dims != 2:
        return (f"{task_name(task)} has a {dims}-D state; the value picture maps max_a Q over "
                "a 2-D state only")
    return None


# --- the map ------------------------------------------------------------------------------------

def one_run(theta, centres, covariances, run: int = 0):
    """``(theta [A, K], features)`` of run ``run`` of a learner's ``theta [R, A, K]`` and basis
    (``centres [R, K, D]``, ``covariances [R, K, D, D]``), on the CPU in float64: what a panel is
    computed from."""
    import torch

    from mixfs_torch.features import NGnet

    theta = theta[run].cpu().to(torch.float64)  # [A, K]
    features = NGnet(centres[run:run + 1].cpu().to(torch.float64),
                     covariances[run:run + 1].cpu().to(torch.float64))
    return theta, features


def grid_states(task: dict, grid: int = GRID, axes: tuple[int, int] = (0, 1)) -> np.ndarray:
    """A ``grid x grid`` map of the task's state box over two of its axes, ``[grid, grid, D]``:
    row ``i`` at the ``i``-th value of ``axes[1]``, column ``j`` at the ``j``-th of
    ``axes[0]``, every other coordinate at the box's centre."""
    low, high = state_box(task)
    i, j = axes
    xx, yy = np.meshgrid(np.linspace(low[i], high[i], grid), np.linspace(low[j], high[j], grid),
                         indexing="xy")
    x = np.broadcast_to((low + high) / 2, (grid, grid, len(low))).copy()
    x[..., i], x[..., j] = xx, yy
    return x


def grid_features(task: dict, features, grid: int = GRID, axes: tuple[int, int] = (0, 1)):
    """One run's features (an NGnet of that run alone) on ``grid_states``, ``[grid, grid, K]``
    (the basis never changes during a job, so a job computes it once)."""
    import torch

    x = torch.as_tensor(grid_states(task, grid, axes), dtype=features.centres.dtype)
    with torch.no_grad():
        return features(x.unsqueeze(0))[0]


def value_map(theta, features, task: dict, grid: int = GRID) -> np.ndarray:
    """``max_a Q(x, a)`` (``theta [A, K]``, ``features`` of one run) on the task's map,
    ``[grid, grid]``."""
    return (grid_features(task, features, grid) @ theta.T).max(dim=-1).values.numpy()


def q_values(theta, features, x: np.ndarray) -> np.ndarray:
    """``Q(x, a)`` for states ``x [..., D]``: ``[..., A]``."""
    import torch

    xt = torch.as_tensor(np.asarray(x, dtype=np.float64)).unsqueeze(0)  # [1, ..., D]
    with torch.no_grad():
        phi = features(xt)[0]  # [..., K]
        return (phi @ theta.T).numpy()


# --- the greedy path ----------------------------------------------------------------------------

class MountainCarRollout:
    """``BatchedMountainCar`` with one run, sent to a fixed start (``MOUNTAIN_CAR_START``) by
    ``reset``; what the greedy trajectory of a ``mountain_car`` job steps."""

    def __init__(self, task: dict, start: tuple[float, float] = MOUNTAIN_CAR_START) -> None:
        from mixfs_torch.envs.mountain_car import BatchedMountainCar

        self.env = BatchedMountainCar(runs=1, action_repeat=task["action_repeat"],
                                      max_steps=task["max_steps"])
        self.start = start

    def reset(self) -> np.ndarray:
        import torch

        # not the env's own reset: that draws the start from run 0's stream
        self.env.position = torch.tensor([self.start[0]], dtype=torch.float64)
        self.env.velocity = torch.tensor([self.start[1]], dtype=torch.float64)
        self.env.t = torch.zeros(1, dtype=torch.long)
        return self.env.observation()[0].numpy()

    def step(self, action: int) -> tuple[np.ndarray, bool, bool]:
        """One decision: ``(x [2], terminated, truncated)``."""
        import torch

        x, _, terminated, truncated = self.env.step(torch.tensor([action]))
        return x[0].numpy(), bool(terminated[0]), bool(truncated[0])

    @property
    def steps(self) -> int:
        """Gymnasium steps since ``reset``."""
        return int(self.env.t[0])

    def close(self) -> None:
        pass


class GymRollout:
    """A Gymnasium environment reset with seed 0, each decision applied for ``repeat`` steps or
    until one ends the episode; action ``a`` is the env's ``first_action + a``."""

    def __init__(self, env, repeat: int = 1, first_action: int = 0) -> None:
        self.env, self.repeat, self.first_action = env, int(repeat), int(first_action)
        self.steps = 0

    def reset(self) -> np.ndarray:
        obs, _ = self.env.reset(seed=0)
        self.steps = 0
        return np.asarray(obs, dtype=np.float64)

    def step(self, action: int) -> tuple[np.ndarray, bool, bool]:
        terminated = truncated = False
        for _ in range(self.repeat):
            obs, _, terminated, truncated, _ = self.env.step(action + self.first_action)
            self.steps += 1
            if terminated or truncated:
                break
        return np.asarray(obs, dtype=np.float64), bool(terminated), bool(truncated)

    def close(self) -> None:
        self.env.close()


def rollout_env(task: dict, env_factory=None):
    """What a greedy rollout on ``task`` steps: ``env_factory(task)``, a Gymnasium environment,
    where given; else the maze's ``Maze2DEnv``, the batched Mountain Car from
    ``MOUNTAIN_CAR_START``, or ``gymnasium.make`` of a ``gym`` task."""
    if env_factory is not None:
        return GymRollout(env_factory(task), task.get("action_repeat", 1))
    if task["env"] == "maze2d":
        from mixfs_torch.envs.maze2d import Maze2DEnv

        return GymRollout(Maze2DEnv(**{k: v for k, v in task.items() if k != "env"}))
    if task["env"] == "mountain_car":
        return MountainCarRollout(task)
    import gymnasium

    env = gymnasium.make(task["id"], **(task.get("kwargs") or {}))
    return GymRollout(env, task["action_repeat"], env.action_space.start)


@dataclass
class Trajectory:
    """A greedy rollout: the states before each decision and after the last ``[T + 1, D]``,
    the actions ``[T]``, the (Gymnasium) steps they took, how the episode ended and, in words,
    ``how``."""

    states: np.ndarray
    actions: np.ndarray
    steps: int
    terminated: bool
    truncated: bool
    how: str


def ending(task: dict, end: np.ndarray, steps: int, decisions: int, terminated: bool,
           truncated: bool) -> str:
    """How a greedy rollout ended, in words: the maze's by where it ended (its goal, outside
    its area), a box task's by its Gymnasium steps (Mountain Car's termination is its goal;
    MountainCar-v0 truncates on the 200th step even where that step reaches the goal)."""
    if task.get("env") == "maze2d":
        if np.linalg.norm(end - np.asarray(task["goal"])) <= task["goal_radius"]:
            return f"reached the goal in {steps} actions"
        if np.any(np.abs(end) > task.get("bound", 1.0)):
            return f"left the area after {steps} actions"
        return f"no goal within {steps} actions" if truncated else f"ended after {steps} actions"
    if terminated:
        return (f"reached the goal in {steps} Gymnasium steps" if is_mountain_car(task)
                else f"terminated after {steps} Gymnasium steps")
    if truncated:
        return f"truncated after {steps} Gymnasium steps"
    return f"stopped after {decisions} decisions"


def greedy_trajectory(theta, features, task: dict, env_factory=None) -> Trajectory:
    """Roll out ``argmax_a Q(x, a)`` from the task's start (``theta [A, K]``, ``features`` of
    one run) in ``rollout_env(task, env_factory)``."""
    env = rollout_env(task, env_factory)
    states, actions = [np.asarray(env.reset(), dtype=np.float64)], []
    terminated = truncated = False
    for _ in range(MAX_PATH):
        if terminated or truncated:
            break
        actions.append(int(np.argmax(q_values(theta, features, states[-1]))))
        x, terminated, truncated = env.step(actions[-1])
        states.append(np.asarray(x, dtype=np.float64))
    env.close()
    return Trajectory(np.stack(states), np.asarray(actions, dtype=np.int64), env.steps,
                      terminated, truncated,
                      ending(task, states[-1], env.steps, len(actions), terminated, truncated))


# --- the panels ---------------------------------------------------------------------------------

def value_panel(task: dict, theta, features, grid: int = GRID,
                env_factory=None) -> ValuePanel:
    """One run's value panel of ``task`` (its ``settings()``): ``max_a Q`` (``theta [A, K]``,
    ``features`` of one run) on its map and the greedy trajectory (``greedy_trajectory``)."""
    path = greedy_trajectory(theta, features, task, env_factory)
    return ValuePanel(value_map(theta, features, task, grid), path.states, path.how,
                      path.actions, goal_line(task))


def error_panel(task: dict, errors, features, caption: str, grid: int = GRID, phi=None,
                axes: tuple[int, int] = (0, 1)) -> ValuePanel:
    """One run's error map (``errors [A, K]``) over two axes of the task's state: the error
    felt at ``x``, ``sum_i phi_i(x) mean_a errors[a, i]`` (``phi``: ``grid_features``, computed
    here from ``features`` where not given), as the planner mixes the units' columns for a state
    there. No path; ``caption`` below the title."""
    phi = grid_features(task, features, grid, axes) if phi is None else phi
    value = (phi @ errors.mean(dim=0).to(phi.dtype)).numpy()
    return ValuePanel(value, None, caption, None, goal_line(task))


# --- the picture --------------------------------------------------------------------------------

#: matplotlib's viridis, its 256 colours rounded to bytes: the map's colours, low to high
VIRIDIS = np.frombuffer(bytes.fromhex(
    "44015444025645045745055946075a46085c460a5d460b5e470d60470e614710634711644713654814674816"
    "6848176948186a481a6c481b6d481c6e481d6f481f7048207148217348237448247548257648267748287848"
    "2979472a7a472c7a472d7b472e7c472f7d46307e46327e46337f463480453581453781453882443983443a83"
    "443b84433d84433e85423f854240864241864142874144874045884046883f47883f48893e49893e4a893e4c"
    "8a3d4d8a3d4e8a3c4f8a3c508b3b518b3b528b3a538b3a548c39558c39568c38588c38598c375a8c375b8d36"
    "5c8d365d8d355e8d355f8d34608d34618d33628d33638d32648e32658e31668e31678e31688e30698e306a8e"
    "2f6b8e2f6c8e2e6d8e2e6e8e2e6f8e2d708e2d718e2c718e2c728e2c738e2b748e2b758e2a768e2a778e2a78"
    "8e29798e297a8e297b8e287c8e287d8e277e8e277f8e27808e26818e26828e26828e25838e25848e25858e24"
    "868e24878e23888e23898e238a8d228b8d228c8d228d8d218e8d218f8d21908d21918c20928c20928c20938c"
    "1f948c1f958b1f968b1f978b1f988b1f998a1f9a8a1e9b8a1e9c891e9d891f9e891f9f881fa0881fa1881fa1"
    "871fa28720a38620a48621a58521a68522a78522a88423a98324aa8325ab8225ac8226ad8127ad8128ae8029"
    "af7f2ab07f2cb17e2db27d2eb37c2fb47c31b57b32b67a34b67935b77937b87838b9773aba763bbb753dbc74"
    "3fbc7340bd7242be7144bf7046c06f48c16e4ac16d4cc26c4ec36b50c46a52c56954c56856c66758c7655ac8"
    "645cc8635ec96260ca6063cb5f65cb5e67cc5c69cd5b6ccd5a6ece5870cf5773d05675d05477d1537ad1517c"
    "d2507fd34e81d34d84d44b86d54989d5488bd6468ed64590d74393d74195d84098d83e9bd93c9dd93ba0da39"
    "a2da37a5db36a8db34aadc32addc30b0dd2fb2dd2db5de2bb8de29bade28bddf26c0df25c2df23c5e021c8e0"
    "20cae11fcde11dd0e11cd2e21bd5e21ad8e219dae319dde318dfe318e2e418e5e419e7e419eae51aece51bef"
    "e51cf1e51df4e61ef6e620f8e621fbe723fde725"
), dtype=np.uint8).reshape(256, 3)
WHITE, BLACK = (255, 255, 255), (0, 0, 0)
GOLD = (255, 215, 0)  # the goal (matplotlib's "gold")
RED = (214, 39, 40)  # the path's end (matplotlib's "tab:red")
#: viridis, and past it (``BAD``) the background: a cell whose value is not finite
COLOURS = np.concatenate([VIRIDIS, np.array([WHITE], dtype=np.uint8)])
BAD = len(VIRIDIS)
# the layout, in pixels: the map's top left corner, the colour bar's width and its gap to the
# map, the room right of the bar for its numbers and its name, and the footer's height
LEFT, TOP, BAR, GAP, RIGHT, FOOT = 8, 36, 14, 10, 64, 20
SIZES = {"maze": (300, 300), "box": (400, 300)}  # the map's width and height
WALL, RING, PATH, DOT = 4, 3, 2, 4  # line widths and the path's end dots' radius


def missing() -> str | None:
    """Why this process cannot draw pictures (Pillow cannot be imported), or None."""
    try:
        import PIL.ImageDraw  # noqa: F401
    except ImportError:
        return "Pillow: pip install 'pillow>=10.1'"
    return None


@functools.cache
def font(size: int):
    """Pillow's own font at ``size`` pixels (its bitmap one, one size, without FreeType)."""
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except (TypeError, ImportError, OSError):  # before 10.1, or without FreeType
        return ImageFont.load_default()


def value_range(value: np.ndarray) -> tuple[float, float]:
    """The colour scale of a map (``colour_range``) over its finite values."""
    finite = value[np.isfinite(value)]
    return colour_range(finite) if finite.size else (-0.5, 0.5)


def colour_index(value: np.ndarray, vmin: float, vmax: float) -> np.ndarray:
    """Each value's colour in ``COLOURS``, as matplotlib picks it from a 256-colour map:
    ``floor(256 (v - vmin) / (vmax - vmin))`` clipped to ``[0, 255]``; ``BAD`` where the value
    is not finite."""
    with np.errstate(invalid="ignore"):
        scaled = (np.asarray(value, dtype=np.float64) - vmin) * (len(VIRIDIS) / (vmax - vmin))
        index = np.clip(np.floor(scaled), 0, len(VIRIDIS) - 1)
    return np.where(np.isfinite(scaled), index, BAD).astype(np.intp)


@dataclass(frozen=True)
class Frame:
    """Where a picture's map lies: the box ``low`` x ``high`` of two state axes, named
    ``names``, drawn ``width`` x ``height`` pixels from the corner ``(LEFT, TOP)``."""

    low: tuple[float, float]
    high: tuple[float, float]
    width: int
    height: int
    names: tuple[str, str] = ("x1", "x2")

    @classmethod
    def of(cls, task: dict, axes: tuple[int, int] = (0, 1)) -> Frame:
        """The frame of ``task``'s pictures over ``axes`` of its state (``state_box``)."""
        low, high = state_box(task)
        i, j = axes
        kind = "maze" if task.get("env") == "maze2d" else "box"
        names = ("position", "velocity") if kind == "box" and is_mountain_car(task) else \
            (f"x{i + 1}", f"x{j + 1}")
        return cls((float(low[i]), float(low[j])), (float(high[i]), float(high[j])),
                   *SIZES[kind], names)

    @property
    def size(self) -> tuple[int, int]:
        """The picture's ``(width, height)``."""
        return LEFT + self.width + GAP + BAR + RIGHT, TOP + self.height + FOOT

    def pixel(self, x, y) -> tuple[Any, Any]:
        """Where the state ``(x, y)`` (numbers or arrays) lies: ``(column, row)`` from the
        picture's top left corner; the pixel ``[floor(row), floor(column)]`` holds it."""
        (x0, y0), (x1, y1) = self.low, self.high
        return (LEFT + (np.asarray(x) - x0) / (x1 - x0) * self.width,
                TOP + (y1 - np.asarray(y)) / (y1 - y0) * self.height)


def picture(task: dict, panel: ValuePanel, title: str, bar: str = VALUE_NAME,
            axes: tuple[int, int] = (0, 1), note: str = "") -> np.ndarray:
    """The picture of ``panel`` on ``task`` (its ``settings()``) over ``axes`` of its state,
    ``[H, W, 3]`` of ``np.uint8`` (RGB), titled ``title`` and how its path ended (or its
    caption); ``bar`` names the colour bar, ``note`` goes after the axes' names below."""
    from PIL import Image, ImageDraw

    frame = Frame.of(task, axes)
    vmin, vmax = value_range(panel.value)
    image = Image.new("RGB", frame.size, WHITE)
    cells = Image.fromarray(COLOURS[colour_index(panel.value[::-1], vmin, vmax)])
    image.paste(cells.resize((frame.width, frame.height), Image.Resampling.NEAREST), (LEFT, TOP))
    draw = ImageDraw.Draw(image)
    right, bottom = LEFT + frame.width, TOP + frame.height
    if task.get("env") == "maze2d":
        for x1, y1, x2, y2 in task.get("walls", ()):
            draw.line([frame.pixel(x1, y1), frame.pixel(x2, y2)], fill=BLACK, width=WALL)
        (c, r), radius = frame.pixel(*task["goal"]), task["goal_radius"] * frame.width / (
            frame.high[0] - frame.low[0])
        for edge, colour, width in ((1, BLACK, RING + 2), (0, GOLD, RING)):  # gold, edged black
            draw.ellipse((c - radius - edge, r - radius - edge, c + radius + edge,
                          r + radius + edge), outline=colour, width=width)
    if panel.goal_line is not None:
        c = float(frame.pixel(panel.goal_line, 0.0)[0])
        for colour, width in ((BLACK, RING + 2), (GOLD, RING)):
            draw.line([(c, TOP), (c, bottom - 1)], fill=colour, width=width)
    if panel.states is not None:
        cols, rows = frame.pixel(panel.states[:, 0], panel.states[:, 1])
        points = list(zip(cols.tolist(), rows.tolist(), strict=True))
        start = frame.pixel(*task["start"]) if task.get("env") == "maze2d" else points[0]
        draw.line(points, fill=WHITE, width=PATH)
        for (c, r), colour in ((start, WHITE), (points[-1], RED)):
            draw.ellipse((c - DOT, r - DOT, c + DOT, r + DOT), fill=colour, outline=BLACK)
    draw.rectangle((LEFT - 1, TOP - 1, right, bottom), outline=BLACK)  # the box's edge
    # the colour bar: row r from the top at the share (height - r - 1/2) / height of the scale
    shares = (frame.height - np.arange(frame.height) - 0.5) / frame.height
    ramp = VIRIDIS[np.minimum((shares * len(VIRIDIS)).astype(np.intp), len(VIRIDIS) - 1)]
    left = right + GAP
    image.paste(Image.fromarray(np.repeat(ramp[:, None], BAR, axis=1)), (left, TOP))
    draw.rectangle((left - 1, TOP - 1, left + BAR, bottom), outline=BLACK)
    for v, y, anchor in ((vmax, TOP, "la"), (vmin, bottom, "ld")):  # + 0.0: no "-0"
        draw.text((left + BAR + 4, y), f"{v + 0.0:.3g}", font=font(10), fill=BLACK, anchor=anchor)
    image.paste(BLACK, (left + BAR + RIGHT - 16, TOP), upright(bar, 11, frame.height))
    # the words: the title and how the path ended above, the axes below
    how = panel.how if panel.states is None else \
        f"{'greedy path' if task.get('env') == 'maze2d' else 'greedy trajectory'}: {panel.how}"
    (x0, y0), (x1, y1) = frame.low, frame.high
    axes_line = (f"{frame.names[0]} from {x0:.3g} to {x1:.3g} across, {frame.names[1]} from "
                 f"{y0:.3g} to {y1:.3g} up" + (f"; {note}" if note else ""))
    for text, y in ((title, 4), (how, 19), (axes_line, bottom + 5)):
        fit_text(draw, text, (frame.size[0] / 2, y), 11, frame.size[0] - 8)
    return np.asarray(image)


def fit_text(draw, text: str, at: tuple[float, float], size: int, width: int) -> None:
    """``text`` in black centred below ``at``, smaller where it is wider than ``width``."""
    while size > 7 and font(size).getlength(text) > width:
        size -= 1
    draw.text(at, text, font=font(size), fill=BLACK, anchor="ma")


@functools.cache
def upright(text: str, size: int, height: int):
    """``text`` turned a quarter anticlockwise, centred in a column ``height`` high, as a mask
    (Pillow ``"L"`` image) 16 pixels wide."""
    from PIL import Image, ImageDraw

    size = next((s for s in range(size, 6, -1) if font(s).getlength(text) <= height), 7)
    line = Image.new("L", (height, 16), 0)
    ImageDraw.Draw(line).text((height / 2, 8), text, font=font(size), fill=255, anchor="mm")
    return line.transpose(Image.Transpose.ROTATE_90)
