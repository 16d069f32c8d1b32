"""``python -m mixfs_torch.analysis model-error`` on any task: a maze job whose model the test
sets by hand (its error worked out from the maze's moves and eq. (3)), tiny CartPole (4-D) and
Acrobot (6-D, which cannot be stepped from a state) jobs with the picture over two axes, the
note without them and ``--no-picture``; and the lines, status 2, that bad input gets from it
and from ``planning-errors``."""

from __future__ import annotations

import json

import helpers
import numpy as np
import pytest
import torch

from mixfs_torch import drawing
from mixfs_torch.analysis import model_error, planning_errors
from mixfs_torch.experiments.control import train
from mixfs_torch.logging import load_checkpoint, save_checkpoint

UP, LEFT, DOWN, RIGHT = range(4)  # the maze's actions: envs.maze2d.DIRECTIONS
MOVES = {UP: (0.0, 0.03), LEFT: (-0.03, 0.0), DOWN: (0.0, -0.03), RIGHT: (0.03, 0.0)}
CARTPOLE = ("env=cartpole", "env.features.n_per_axis=2")  # 2^4 = 16 units
ACROBOT = ("env=acrobot", "env.features.n_per_axis=2")  # 2^6 = 64 units


def run(*argv: str, capsys, verb=model_error) -> tuple[int, str, str]:
    """The verb's exit status (a refusal exits), stdout and stderr."""
    try:
        code = verb.main([str(a) for a in argv])
    except SystemExit as exit:
        code = exit.code
    out, err = capsys.readouterr()
    return code, out, err


def refusal(verb: str, line: str) -> str:
    """The one line a refusal of the entry point's ``verb`` writes on stderr."""
    return f"python -m mixfs_torch.analysis {verb}: error: {line}\n"


def hand_phi(x, centres, variance) -> np.ndarray:
    """Eq. (3) for equal isotropic covariances ``variance * I``: the determinants cancel."""
    d2 = ((np.asarray(centres) - np.asarray(x)) ** 2).sum(-1)
    g = np.exp(-d2 / (2 * variance))
    return g / g.sum()


def moved(x, y, action):
    """Ten sub-steps of the action added one by one, as the maze adds them; None where one
    leaves the area ``[-1, 1]^2`` (the episode ends there, and its true column is 0)."""
    dx, dy = MOVES[action]
    for _ in range(10):
        x, y = x + dx, y + dy
        if abs(x) > 1 or abs(y) > 1:
            return None
    return x, y


@pytest.fixture(scope="module")
def maze_job(tmp_path_factory):
    """A Simple job in the open maze on the clean 2 x 2 grid (units at the area's corners,
    standard deviation 0.4 x 2), 2 runs, run 0's model set to F = 0."""
    folder = tmp_path_factory.mktemp("maze")
    cfg = helpers.compose("navigate", "model=simple", "env.map=open",
                          "env.features.n_per_axis=[2,2]", "env.features.noise=0", runs=2,
                          episodes=1, tensorboard=False, keep_checkpoint=False)
    metrics = train(cfg, output_dir=folder)
    state = load_checkpoint(folder / "model_state.pt")
    state["model"]["F"][0] = 0.0  # the planner's columns of run 0: all zero
    save_checkpoint(folder / "model_state.pt", state)
    return folder, metrics, state


@pytest.mark.xdist_group("model_error_maze")
def test_a_model_set_by_hand_has_the_error_worked_out_by_hand(maze_job, capsys):
    folder, metrics, state = maze_job
    centres = state["centres"][0].numpy()
    np.testing.assert_allclose(np.abs(centres), 1.0)  # the four corners
    variance = 0.8 ** 2
    torch.testing.assert_close(state["covariances"][0],
                               variance * torch.eye(2, dtype=torch.float64).expand(4, 2, 2))
    # F = 0: each column's error is the norm of its true column, phi(T(c_i, a)), or 0 where
    # the action leaves the area (from a corner outwards: two of the four actions)
    errors = np.zeros((4, 4))
    for a in range(4):
        for i, (x, y) in enumerate(centres):
            to = moved(x, y, a)
            if to is not None:
                errors[a, i] = np.linalg.norm(hand_phi(to, centres, variance))
    assert (errors == 0).sum() == 8
    mass = state["feature_mass"][0].numpy()
    hand = errors.mean()
    hand_visited = (mass * errors).sum() / mass.sum()
    found = model_error.inspect(folder)
    assert float(found["matrix_error"][0]) == pytest.approx(hand, rel=1e-12)
    assert float(found["matrix_error_visited"][0]) == pytest.approx(hand_visited, rel=1e-12)
    # run 1, learned in the job, one run at a time here: the job's own batched numbers
    plain, visited = (metrics["model_errors"][k] for k in ("matrix_error",
                                                            "matrix_error_visited"))
    assert float(found["matrix_error"][1]) == pytest.approx(plain[1], rel=1e-12)
    assert float(found["matrix_error_visited"][1]) == pytest.approx(visited[1], rel=1e-12)
    code, out, err = run(folder, capsys=capsys)
    assert code == 0 and err == ""
    assert "Dyna-MG(Simple) on maze2d: 2 runs kept of 2, 4 actions x 4 units, a 2-D state" in out
    assert f"    0  {hand:12.4f}  {hand_visited:20.4f}" in out
    assert f"  matrix_error (mean over units and actions of |F_a e_i - phi(T(c_i, a))|): " \
           f"{(hand + plain[1]) / 2:.4f}" in out
    assert out.rstrip().endswith(f"wrote {folder / 'model_error.png'}")
    from PIL import Image

    assert Image.open(folder / "model_error.png").size == (396, 356)


@pytest.mark.xdist_group("model_error_maze")
def test_bad_input_is_one_line_and_status_2(maze_job, tmp_path, capsys):
    folder, _, _ = maze_job
    cases = {("--run", "2"): "--run must be in [0, 2), the job's runs; got 2",
             ("--axes", "1,0"): "--axes 1,0: a 2-D state's picture is over its axes 0,1",
             ("--axes", "0"): "--axes takes two axes i,j, got '0'"}
    for extra, line in cases.items():
        code, out, err = run(folder, *extra, capsys=capsys)
        assert (code, out, err) == (2, "", refusal("model-error", line))
    code, out, err = run(tmp_path, capsys=capsys)
    assert code == 2 and err.count("\n") == 1 and "metrics.json: missing" in err
    # a job whose model class cannot be imported where it is inspected
    moved_job = tmp_path / "moved"
    moved_job.mkdir()
    metrics = json.loads((folder / "metrics.json").read_text())
    metrics["config"]["model"]["_target_"] = "no_such_module.ClipMixFS"
    (moved_job / "metrics.json").write_text(json.dumps(metrics))
    (moved_job / "model_state.pt").write_bytes((folder / "model_state.pt").read_bytes())
    code, out, err = run(moved_job, capsys=capsys)
    assert code == 2 and out == "" and err.count("\n") == 1, err
    assert "the job's model class 'no_such_module.ClipMixFS' cannot be imported" in err
    assert "No module named 'no_such_module'" in err and "Traceback" not in err
    # a job without an agent (an accuracy job's metrics.json): no planner, so no matrix error
    del metrics["agent"]
    (moved_job / "metrics.json").write_text(json.dumps(metrics))
    code, out, err = run(moved_job, capsys=capsys)
    assert (code, out, err) == (2, "", refusal("model-error", f"{moved_job / 'metrics.json'}: "
                                               "no 'agent'; the model's error is a control job's"))


@pytest.fixture(scope="module")
def cartpole_job(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cartpole")
    metrics = train(helpers.compose("control", *CARTPOLE, runs=2, episodes=2,
                                    tensorboard=False), output_dir=folder)
    return folder, metrics


@pytest.mark.xdist_group("model_error_cartpole")
def test_a_4d_job_gets_its_summaries_and_a_note_without_axes(cartpole_job, capsys):
    folder, metrics = cartpole_job
    code, out, err = run(folder, capsys=capsys)
    assert code == 0 and err == ""
    assert "Dyna-MG(MixFS) on gym (CartPole-v1): 2 runs kept of 2, 2 actions x 16 units, " \
           "a 4-D state" in out
    plain = metrics["model_errors"]["matrix_error"]
    for r in range(2):  # one run at a time here, in one batch in the job
        assert f"  {r:3d}  {plain[r]:12.4f}" in out
    assert "predecessor links (max_a F_a[i, j] > th2 = 0.3, j != i)" in out
    assert out.rstrip().endswith("no picture: the state is 4-D; --axes i,j draws the error "
                                 "over two of its axes, the others at the box's centre")
    assert not (folder / "model_error.png").exists()
    code, out, _ = run(folder, "--no-picture", capsys=capsys)
    assert code == 0 and "no picture" not in out and "wrote" not in out


@pytest.mark.xdist_group("model_error_cartpole")
def test_a_4d_jobs_picture_over_two_axes(cartpole_job, tmp_path, capsys):
    folder, _ = cartpole_job
    out_png = tmp_path / "axes.png"
    code, out, err = run(folder, "--axes", "0,2", "--out", out_png, capsys=capsys)
    assert code == 0 and err == "" and out.rstrip().endswith(f"wrote {out_png}")
    from PIL import Image

    picture = np.asarray(Image.open(out_png).convert("RGB"))
    assert picture.shape == (356, 496, 3)  # a box's: the map 400 x 300
    # the map's pixels are all viridis's: an error map has no walls and no path
    inside = picture[36:336, 8:408].reshape(-1, 3)
    assert np.isin(inside.view([("", inside.dtype)] * 3),
                   drawing.VIRIDIS.view([("", np.uint8)] * 3)).all()
    code, _, err = run(folder, "--axes", "0,4", capsys=capsys)
    assert code == 2 and err == refusal("model-error", "--axes takes two distinct axes in "
                                        "[0, 4) of the job's 4-D state, got '0,4'")


@pytest.mark.quick
def test_the_picture_of_two_axes_holds_the_others_at_the_boxs_centre():
    task = {"env": "gym", "id": "CartPole-v1", "low": [-2.4, -3.0, -0.21, -3.0],
            "high": [2.4, 3.0, 0.21, 3.0]}
    x = drawing.grid_states(task, 3, (0, 2))
    assert x.shape == (3, 3, 4)
    # row i at the i-th x3 (from -0.21), column j at the j-th x1 (from -2.4); x2 = x4 = 0
    assert x[0].tolist() == [[-2.4, 0.0, -0.21, 0.0], [0.0, 0.0, -0.21, 0.0],
                             [2.4, 0.0, -0.21, 0.0]]
    assert x[2, 1].tolist() == [0.0, 0.0, 0.21, 0.0]
    frame = drawing.Frame.of(task, (0, 2))
    assert (frame.low, frame.high, frame.names) == ((-2.4, -0.21), (2.4, 0.21), ("x1", "x3"))


def test_a_task_that_cannot_be_stepped_gets_what_needs_no_true_columns(tmp_path, capsys):
    metrics = train(helpers.compose("control", *ACROBOT, runs=2, episodes=1,
                                    tensorboard=False), output_dir=tmp_path)
    for extra in ((), ("--axes", "0,1")):
        code, out, err = run(tmp_path, *extra, capsys=capsys)
        assert code == 0 and err == ""
        lines = out.splitlines()
        assert lines[0] == ("Dyna-MG(MixFS) on gym (Acrobot-v1): 2 runs kept of 2, 64 units, "
                            "a 6-D state")
        assert lines[1].startswith("  matrix_error: none: Acrobot-v1 cannot be stepped from "
                                   "any state through the bridge")
        assert lines[2].startswith("  predecessor links (max_a F_a[i, j] > th2 = 0.3, j != i): ")
        assert "against" not in lines[2]  # no true columns to hold them against
        rms = metrics["model_errors"]["feature_rms"]
        assert lines[3].startswith(f"  feature_rms (the job's feature RMS on the real steps): "
                                   f"{np.mean(rms):.4f}")
        assert lines[-1] == "no picture: the job has no matrix error to draw"
    assert not (tmp_path / "model_error.png").exists()


def test_planning_errors_structure_leaves_a_job_without_th2_out_and_names_it(tmp_path, capsys):
    sweep = tmp_path / "sweep"
    for agent in ("dyna_random_simple", "dyna_simple"):
        train(helpers.compose("navigate", f"agent={agent}", runs=2, episodes=1,
                              tensorboard=False), output_dir=sweep / agent)
    code, out, err = run(sweep, "--structure", capsys=capsys, verb=planning_errors)
    assert code == 0 and "Traceback" not in err
    table, _, notes = out.partition("Not in the table")
    variants = [row.split("|")[2].strip() for row in table.splitlines() if row.startswith("| no")]
    assert variants == ["Simple"]  # Dyna-MG(Simple)'s row; Dyna-Random's job is named below
    (line,) = [x for x in notes.splitlines() if "dyna_random_simple" in x]
    assert "--structure counts Dyna-MG's predecessor links" in line
    assert "its planner (dyna_random) has no th2" in line
    # without --structure both make rows, each its own variant: two planners are never pooled
    code, out, err = run(sweep, capsys=capsys, verb=planning_errors)
    table = out.partition("\n\n")[0]
    variants = [row.split("|")[2].strip() for row in table.splitlines() if row.startswith("| no")]
    assert code == 0 and sorted(variants) == ["Simple", "dyna_random: Simple"]


def test_planning_errors_structure_without_th2_is_one_line(tmp_path, capsys):
    train(helpers.compose("navigate", "agent=dyna_random_simple", runs=2, episodes=1,
                          tensorboard=False), output_dir=tmp_path / "random")
    code, out, err = run(tmp_path / "random", "--structure", capsys=capsys, verb=planning_errors)
    assert code == 2 and out == "" and err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(refusal("planning-errors", "")[:-1])
    assert "--structure counts Dyna-MG's predecessor links" in err
    assert "its planner (dyna_random) has no th2" in err
    # and a folder without a job of an agent with a model: the error of runs_frame, one line
    train(helpers.compose("navigate", "agent=q0", runs=1, episodes=1, tensorboard=False),
          output_dir=tmp_path / "q0")
    code, out, err = run(tmp_path / "q0", capsys=capsys, verb=planning_errors)
    assert (code, out, err) == (2, "", refusal(  # and why the one job makes no row
        "planning-errors", "no complete job of an agent with a model and its matrix errors: "
        f"{tmp_path / 'q0'}: its agent (Q(0)) has no model, so no model errors"))


def test_planning_errors_keeps_two_sources_of_one_class_apart(tmp_path, capsys):
    # a job of a class of one's own, and a copy whose metrics say its file was another then
    first, second = tmp_path / "first", tmp_path / "second"
    train(helpers.compose("navigate", "model._target_=own_model_example.HalfMatrix", runs=2,
                          episodes=1, tensorboard=False), output_dir=first)
    metrics = json.loads((first / "metrics.json").read_text())
    source, metrics["agent"]["model_source"] = metrics["agent"]["model_source"], "0" * 64
    second.mkdir()
    (second / "metrics.json").write_text(json.dumps(metrics))
    code, out, err = run(first, second, capsys=capsys, verb=planning_errors)
    assert code == 0 and "Not in the table" not in out
    for digest in (source[:12], "0" * 12):  # one row each, by the digest's first 12 digits
        assert out.count(f"| own_model_example.HalfMatrix: MixFS, two-step, "
                         f"agent.model_source={digest} |") == 1
