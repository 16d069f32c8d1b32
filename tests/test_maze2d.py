"""The 2-D navigation task (section 5.1): hand-worked moves, the Gymnasium API, the batched twin.

The default wall runs from a = (-0.1, 1.0) to b = (0.1, -0.2): w = b - a = (0.2, -1.2),
|w|^2 = 1.48, and at height y it stands at x = -0.1 + (1 - y) / 6. A right sub-step (0.03, 0)
slides by (0.03 * 0.2 / 1.48) w = (0.0012, -0.0072) / 1.48, an up sub-step (0, 0.03) by
(0.03 * -1.2 / 1.48) w = (-0.0072, 0.0432) / 1.48; sliding keeps the robot's gap to the wall.
"""

from __future__ import annotations

import importlib
import json
import math
import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import mixfs_torch.envs
from mixfs_torch.envs import MAZE2D_ID, BatchedMaze2D, Maze2DEnv

# every test here is in the quick tier (make check)
pytestmark = pytest.mark.quick

UP, LEFT, DOWN, RIGHT = range(4)

# A wedge of two walls: A is the line x + y = 0.2 above y = 0, B the x-axis from -0.5 to 0.5.
WEDGE = [[0.0, 0.2, 0.2, 0.0], [-0.5, 0.0, 0.5, 0.0]]

# A maze around the start (-0.8, 0.1): a wall 0.3 to its right (a right action's 10th sub-step
# would cross it by rounding and stays put), a shelf above meeting that wall's top, a slanted
# wall below, and a wedge further right.
MAZE = [
    [-0.5, -0.5, -0.5, 0.6],
    [-0.9, 0.6, -0.5, 0.6],
    [-0.9, -0.3, -0.6, -0.6],
    [0.0, 0.2, 0.3, -0.1],
    [-0.2, -0.1, 0.5, -0.1],
]

# (task keywords, action, position after it, reward, terminated), each worked out by hand.
HAND_CASES = {
    # A free action moves 10 x 0.03 = 0.3; the wall at y = 0.1 is at x = 0.05, out of reach.
    "free up": ({}, UP, (-0.8, 0.4), -0.003, False),
    "free down": ({}, DOWN, (-0.8, -0.2), -0.003, False),
    "free right": ({}, RIGHT, (-0.5, 0.1), -0.003, False),
    # -0.8 - 6 x 0.03 = -0.98 is inside; the 7th sub-step reaches -1.01 and ends the episode.
    "leave left": ({}, LEFT, (-1.01, 0.1), -0.503, True),
    # At y = 0.4 the wall is at x = 0: the 1st sub-step ends at -0.02, the 2nd would cross, so
    # the 2nd..10th slide (the gap of 0.02 stays below 0.03).
    "slide right": (
        {"start": (-0.05, 0.4)}, RIGHT, (-0.02 + 9 * 0.0012 / 1.48, 0.4 - 9 * 0.0072 / 1.48),
        -0.003, False,
    ),
    # At y = 0.6 the wall is at x = -1/30, so at x = -0.05 it is at y = 0.7: three free
    # sub-steps to 0.69, then the gap of 0.01 makes the other 7 slide up along it.
    "slide up": (
        {"start": (-0.05, 0.6)}, UP, (-0.05 - 7 * 0.0072 / 1.48, 0.69 + 7 * 0.0432 / 1.48),
        -0.003, False,
    ),
    # Near the wall's lower end: after 4 slides y = -0.19946 (still beside the wall), after the
    # 5th y = -0.20432 is below its end b, and the last 5 sub-steps are free.
    "slide off the end": (
        {"start": (0.08, -0.18)}, RIGHT, (0.23 + 0.006 / 1.48, -0.18 - 0.036 / 1.48),
        -0.003, False,
    ),
    # From (0.185, 0.01) right crosses A at x = 0.19; the slide on A, (0.015, -0.015), would
    # end at (0.2, -0.005) across B: no sub-step moves.
    "stuck in a wedge": (
        {"walls": WEDGE, "start": (0.185, 0.01)}, RIGHT, (0.185, 0.01), -0.003, False,
    ),
    # Without B the first sub-step slides to (0.2, -0.005), below A's end, then 9 go free.
    "one slide, then free": (
        {"walls": WEDGE[:1], "start": (0.185, 0.01)}, RIGHT, (0.47, -0.005), -0.003, False,
    ),
    # Moving along a wall's own line: overlapping it counts as touching, and the slide (the
    # move itself) touches too, so the 7th sub-step, from -0.02 to 0.01, stays put ...
    "along a wall's line, into it": (
        {"walls": [[0.0, 0.5, 0.5, 0.5]], "start": (-0.2, 0.5)}, RIGHT, (-0.02, 0.5), -0.003, False,
    ),
    # ... while beyond the wall's end the line is free.
    "along a wall's line, past its end": (
        {"walls": [[0.0, 0.5, 0.5, 0.5]], "start": (0.6, 0.5)}, RIGHT, (0.9, 0.5), -0.003, False,
    ),
    # The goal disc starts at x = 0.6 on y = 0: 0.58 after 6 sub-steps, 0.61 after the 7th.
    "goal on the axis": ({"start": (0.4, 0.0)}, RIGHT, (0.61, 0.0), 0.997, True),
    # On y = 0.1: (x - 0.75)^2 <= 0.0225 - 0.01 needs x >= 0.6382; 0.61 misses, 0.64 is in.
    "goal off the axis": ({"start": (0.4, 0.1)}, RIGHT, (0.64, 0.1), 0.997, True),
}


def _assert_close(actual: torch.Tensor, expected, atol: float = 1e-12) -> None:
    """Elementwise ``|actual - expected| <= atol`` (a light torch.testing.assert_close)."""
    expected = torch.as_tensor(expected, dtype=actual.dtype)
    assert actual.shape == expected.shape, (actual.shape, expected.shape)
    error = (actual - expected).abs().max().item()
    assert error <= atol, f"max error {error:.3g} > {atol:g}:\n{actual}\n{expected}"


def _reference_step(env: Maze2DEnv, action: int) -> tuple[np.ndarray, float, bool, bool]:
    _, reward, terminated, truncated, _ = env.step(action)
    return env.position, reward, terminated, truncated


@pytest.mark.parametrize(
    "task, action, position, reward, terminated", HAND_CASES.values(), ids=HAND_CASES.keys()
)
def test_hand_worked_action(task, action, position, reward, terminated):
    env = Maze2DEnv(**task)
    env.reset(seed=0)
    got_position, got_reward, got_terminated, truncated = _reference_step(env, action)
    np.testing.assert_allclose(got_position, position, rtol=0, atol=1e-12)
    assert got_reward == pytest.approx(reward, abs=1e-12)
    assert (got_terminated, truncated) == (terminated, False)

    batched = BatchedMaze2D(3, **task)
    out = batched.step(torch.full((3,), action))
    _assert_close(out[0], [position] * 3)
    _assert_close(out[1], [reward] * 3)
    assert out[2].tolist() == [terminated] * 3 and out[3].tolist() == [False] * 3


@pytest.mark.parametrize("max_steps", [100, 3])
def test_truncation_after_max_steps(max_steps):
    # Up and down on the open map forever: no termination, so only the count ends the episode.
    env = Maze2DEnv(map="open", max_steps=max_steps)
    batched = BatchedMaze2D(2, map="open", max_steps=max_steps)
    env.reset()
    for i in range(1, max_steps + 1):
        action = UP if i % 2 else DOWN
        _, _, terminated, truncated = _reference_step(env, action)
        _, _, b_terminated, b_truncated = batched.step(torch.full((2,), action))
        assert not terminated and not b_terminated.any()
        assert truncated == (i == max_steps) and b_truncated.tolist() == [i == max_steps] * 2
    assert env.t == max_steps and batched.t.tolist() == [max_steps] * 2


@pytest.mark.parametrize("render_mode", [None, "rgb_array"])
@pytest.mark.parametrize("map", ["wall", "open"])
def test_env_checker_without_warnings(map, render_mode):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gymnasium.make(MAZE2D_ID, map=map, render_mode=render_mode)
        check_env(env.unwrapped)
        check_env(env)
        env.close()


def test_make_passes_keywords_and_reregistering_is_silent():
    env = gymnasium.make(MAZE2D_ID, walls=WEDGE, max_steps=7)
    assert isinstance(env.unwrapped, Maze2DEnv)
    assert env.unwrapped.task.walls == tuple(tuple(w) for w in WEDGE)
    assert env.unwrapped.task.max_steps == 7
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        importlib.reload(mixfs_torch.envs)


def test_spaces_hold_the_final_position_outside():
    env = Maze2DEnv()
    env.reset()
    obs, *_ = env.step(LEFT)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    assert env.observation_space.high.tolist() == pytest.approx([1.03, 1.03])
    assert env.action_space.n == 4


@pytest.mark.parametrize(
    "walls, index",
    [
        ([[0.0, 0.0, 1.0]], 0),
        ([[0.0, 0.0, 1.0, math.nan]], 0),
        ([[0.0, 0.0, 1.0, 1.0], [0.0, math.inf, 1.0, 1.0]], 1),
        ([[0.0, 0.0, "1", 1.0]], 0),
        ([[0.0, 0.0, 1.0, 1.0], 0.5], 1),
        ([[0.2, 0.3, 0.2, 0.3]], 0),  # zero length: no direction to slide along
    ],
)
@pytest.mark.parametrize(
    "env_class", [Maze2DEnv, lambda **kw: BatchedMaze2D(2, **kw)], ids=["env", "batched"]
)
def test_bad_walls_raise(walls, index, env_class):
    with pytest.raises(ValueError, match=rf"walls\[{index}\]"):
        env_class(walls=walls)


def test_bad_map_and_start_raise():
    with pytest.raises(ValueError, match="map = .spiral. is not allowed: wall or open"):
        Maze2DEnv(map="spiral")
    with pytest.raises(ValueError, match="start"):
        BatchedMaze2D(2, start=(1.5, 0.0))


@pytest.mark.parametrize(
    "task, redone",
    [({"map": "wall"}, True), ({"map": "open"}, False), ({"walls": MAZE}, True)],
    ids=["wall", "open", "maze"],
)
def test_batched_equals_reference_step_for_step(task, redone, device="cpu"):
    runs, steps = 8, 400
    generator = torch.Generator().manual_seed(0)
    # Rightward-leaning actions take the robots to the walls; some runs sit out some steps.
    probs = torch.tensor([0.25, 0.15, 0.25, 0.35])
    batched = BatchedMaze2D(runs, device=device, **task)
    refs = [Maze2DEnv(**task) for _ in range(runs)]
    for env in refs:
        env.reset()
    for i in range(steps):
        action = torch.multinomial(probs, runs, replacement=True, generator=generator)
        active = torch.rand(runs, generator=generator) < 0.85
        use_mask = i % 3 != 0
        if not use_mask:
            active[:] = True
        out = batched.step(action.to(device), active.to(device) if use_mask else None)

        expected = [
            _reference_step(env, a) if on else (env.position, 0.0, False, False)
            for env, a, on in zip(refs, action.tolist(), active.tolist(), strict=True)
        ]
        position, reward, terminated, truncated = (t.cpu() for t in out)
        _assert_close(position, np.array([e[0] for e in expected]))
        _assert_close(reward, [e[1] for e in expected])
        assert terminated.tolist() == [e[2] for e in expected]
        assert truncated.tolist() == [e[3] for e in expected]

        done = terminated | truncated
        for r in done.nonzero().view(-1).tolist():
            refs[r].reset()
        batched.reset(done.to(device))
        assert batched.t.tolist() == [env.t for env in refs]
    # The walled maps must have sent runs through the sub-step loop, not only the fast path.
    assert (batched.sequential_steps > 50) == redone


@pytest.mark.parametrize(
    "start, action, redone",
    [
        ((-0.8, 0.1), UP, False),  # far from the wall
        ((-0.2, -0.5), RIGHT, False),  # crosses the wall's line at x = 0.15, below its end
        ((-0.05, 0.4), RIGHT, True),  # slides along it
    ],
)
def test_only_moves_that_touch_a_wall_are_redone(start, action, redone):
    batched = BatchedMaze2D(3, start=start)
    batched.step(torch.full((3,), action))
    assert batched.sequential_steps == (3 if redone else 0)


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_batched_equals_reference_on_cuda():
    test_batched_equals_reference_step_for_step({"walls": MAZE}, True, device="cuda")


def test_inactive_runs_do_not_move_even_when_outside():
    batched = BatchedMaze2D(4)
    first = batched.step(torch.tensor([LEFT, UP, RIGHT, DOWN]))
    assert first[2].tolist() == [True, False, False, False]  # run 0 left the area
    before, t_before = batched.position.clone(), batched.t.clone()
    active = torch.tensor([False, True, False, True])
    position, reward, terminated, truncated = batched.step(torch.tensor([UP, UP, UP, UP]), active)
    assert torch.equal(position[~active], before[~active])
    assert reward[~active].tolist() == [0.0, 0.0]
    assert not terminated[~active].any() and not truncated[~active].any()
    assert batched.t.tolist() == (t_before + active).tolist()
    _assert_close(position[1], [-0.8, 0.7])


def test_reset_mask_and_state_dict_round_trip():
    batched = BatchedMaze2D(3)
    batched.step(torch.tensor([UP, DOWN, RIGHT]))
    position = batched.reset(torch.tensor([False, True, False]))
    assert position[1].tolist() == [-0.8, 0.1]
    assert batched.t.tolist() == [1, 0, 1]

    state = batched.state_dict()
    copy = BatchedMaze2D(3)
    copy.load_state_dict(state)
    action = torch.tensor([RIGHT, RIGHT, UP])
    for a, b in zip(batched.step(action), copy.step(action), strict=True):
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match="position"):
        BatchedMaze2D(2).load_state_dict(state)


def test_batched_float32_follows_float64():
    action = torch.tensor([DOWN, RIGHT, LEFT, RIGHT])  # free, free, out, then a slide
    f32, f64 = BatchedMaze2D(4, dtype=torch.float32), BatchedMaze2D(4)
    for _ in range(3):
        out32, out64 = f32.step(action), f64.step(action)
        assert out32[0].dtype == out32[1].dtype == torch.float32
        _assert_close(out32[0], out64[0], atol=1e-5)
        assert torch.equal(out32[2], out64[2]) and torch.equal(out32[3], out64[3])


def test_importing_the_package_registers_the_maze_in_a_fresh_interpreter():
    # Gymnasium's convention: import the package, then make its env by id
    code = ("import json, sys, mixfs_torch, gymnasium\n"
            "torch_loaded = 'torch' in sys.modules\n"  # a sweep's launching process starts fast
            "env = gymnasium.make('mixfs_torch/Maze2D-v0', map='open')\n"
            "obs, _ = env.reset(seed=0)\n"
            "print(json.dumps({'torch': torch_loaded, 'env': type(env.unwrapped).__name__,\n"
            "                  'walls': env.unwrapped.task.walls, 'obs': obs.tolist()}))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    made = json.loads(done.stdout)
    assert made["torch"] is False
    assert made["env"] == "Maze2DEnv" and made["walls"] == []
    np.testing.assert_allclose(made["obs"], [-0.8, 0.1], rtol=1e-7)


# --- render() ------------------------------------------------------------------------------------
# The image of side S leaves a margin of m = round(S / 40) pixels and spans the area [-1, 1]^2 with
# the rest, (S - 2m) / 2 pixels per unit: at S = 400, m = 10 and 190 px per unit, so the point
# (x, y) lies in the pixel [row, column] = [floor(10 + 190 (1 - y)), floor(10 + 190 (x + 1))].
GOLD, GOAL_EDGE, BLACK = (255, 215, 0), (51, 51, 51), (0, 0, 0)
WHITE, RED, BACKGROUND = (255, 255, 255), (214, 39, 40), (235, 235, 235)


def _pixel(x: float, y: float, size: int = 400) -> tuple[int, int]:
    """``[row, column]`` of the pixel that holds ``(x, y)`` in an image of side ``size``."""
    margin = round(size / 40)
    scale = (size - 2 * margin) / 2
    return math.floor(margin + (1 - y) * scale), math.floor(margin + (x + 1) * scale)


def _colour(image: np.ndarray, row: int, column: int) -> tuple[int, ...]:
    return tuple(int(c) for c in image[row, column])


def test_render_draws_the_maze_where_its_parts_are():
    env = Maze2DEnv(render_mode="rgb_array")
    env.reset(seed=0)
    image = env.render()
    assert image.shape == (400, 400, 3) and image.dtype == np.uint8
    # The goal's centre (0.75, 0): column 10 + 190 x 1.75 = 342.5, row 10 + 190 = 200; its edge
    # (2 px wide) at x = 0.9 is column 371, half a pixel from pixel 370's centre.
    assert _colour(image, 200, 342) == GOLD
    assert _colour(image, 200, 370) == GOAL_EDGE
    # The wall stands at x = 0 at y = 0.4 (row 124, column 200), 8 px thick; 15 px to its right,
    # background. Its lower end b = (0.1, -0.2) is row 238, column 219; at y = -0.3, below it,
    # row 257: background.
    assert _colour(image, 124, 200) == BLACK
    assert _colour(image, 124, 215) == BACKGROUND
    assert _colour(image, 238, 219) == BLACK
    assert _colour(image, 257, 219) == BACKGROUND
    # The start (-0.8, 0.1): row 181, column 48, white before a step; the robot there shows as a
    # red ring around it (8.5 px from its centre: beyond the start's 7.2 px, inside the robot's
    # 11.2 px).
    assert _colour(image, 181, 48) == WHITE
    assert _colour(image, 181, 56) == RED
    # Far from everything, (0.5, -0.8): row 352, column 295. The border x1 = -1 is column 10,
    # the margin left of it white.
    assert _colour(image, 352, 295) == BACKGROUND
    assert _colour(image, 300, 10) == BLACK
    assert _colour(image, 300, 13) == BACKGROUND
    assert _colour(image, 300, 3) == WHITE
    assert _pixel(0.75, 0.0) == (200, 342) and _pixel(-0.8, 0.1)[0] == 181
    assert env.pixel(0.75, 0.0) == pytest.approx((342.5, 200.0))  # (column, row)


def test_render_follows_the_robot():
    env = Maze2DEnv(render_mode="rgb_array")
    before_reset = env.render()  # the robot at the start
    env.reset()
    at_start = env.render()
    assert np.array_equal(before_reset, at_start)
    for _ in range(3):
        env.step(DOWN)
    x, y = env.position  # (-0.8, -0.8)
    np.testing.assert_allclose((x, y), (-0.8, -0.8), atol=1e-12)
    image = env.render()
    assert _colour(image, *_pixel(x, y)) == RED
    assert _colour(image, 181, 48) == WHITE  # the start stays
    assert _colour(image, 181, 56) == BACKGROUND  # and the robot has left it
    image[:] = 0  # a fresh array each time: writing into one leaves the next alone
    assert _colour(env.render(), 352, 295) == BACKGROUND
    # Leaving the area: the robot is drawn in the margin, partly off the area.
    env.reset()
    env.step(LEFT)
    x, y = env.position  # (-1.01, 0.1): column 10 - 1.9 = 8.1
    assert _colour(env.render(), *_pixel(x, y)) == RED


def test_render_a_custom_maze_and_size():
    # The README's maze at S = 200: m = 5, 95 px per unit, walls 4 px thick.
    walls = [[-0.5, 1.0, -0.5, -0.5], [0.3, -1.0, 0.3, 0.4]]
    env = gymnasium.make(MAZE2D_ID, walls=walls, render_mode="rgb_array", render_size=200)
    env.reset()
    image = env.render()
    assert image.shape == (200, 200, 3) and image.dtype == np.uint8
    # x = -0.5 is column 52.5; at y = 0, row 100; below its end, at y = -0.7, row 166.
    assert _pixel(-0.5, 0.0, 200) == (100, 52)
    assert _colour(image, 100, 52) == BLACK
    assert _colour(image, 166, 52) == BACKGROUND
    # x = 0.3 is column 128.5; at y = -0.5, row 147; above its end, at y = 0.6, row 43.
    assert _colour(image, 147, 128) == BLACK
    assert _colour(image, 43, 128) == BACKGROUND
    # Where the default map's wall would be (x = 0 at y = 0.4): background.
    assert _colour(image, *_pixel(0.0, 0.4, 200)) == BACKGROUND
    assert _colour(image, *_pixel(0.75, 0.0, 200)) == GOLD
    env.close()


@pytest.mark.parametrize("size", [32, 201])
def test_render_size(size):
    env = Maze2DEnv(render_mode="rgb_array", render_size=size)
    env.reset()
    image = env.render()
    assert image.shape == (size, size, 3) and image.dtype == np.uint8
    assert _colour(image, *_pixel(0.75, 0.0, size)) == GOLD


def test_render_modes_and_sizes_refused():
    with pytest.raises(ValueError, match=r"render_mode = 'human' is not allowed: "
                                         r"None \(no rendering\) or 'rgb_array'"):
        Maze2DEnv(render_mode="human")
    with pytest.raises(ValueError, match="render_size = 8 is not allowed: an integer >= 32"):
        Maze2DEnv(render_mode="rgb_array", render_size=8)
    env = Maze2DEnv()  # no render mode: render() warns, as Gymnasium's envs do, and draws nothing
    env.reset()
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def test_check_env_with_rgb_array_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gymnasium.make(MAZE2D_ID, walls=MAZE, render_mode="rgb_array")
        assert env.unwrapped.render_mode == "rgb_array"
        check_env(env)
        env.close()
