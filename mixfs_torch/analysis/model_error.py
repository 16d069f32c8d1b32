"""A finished job's transition matrix against its task, inspected afterwards.

    python -m mixfs_torch.analysis.model_error outputs/navigate/2026-01-01/12-00-00
    python -m mixfs_torch.analysis.model_error JOB_DIR --run 3 --out run3_error.png
    python -m mixfs_torch.analysis.model_error CARTPOLE_JOB --axes 0,2    # a 4-D state's picture

It reads what the job kept (``model_state.pt``: the dynamics model's parameters, the feature
mass and the basis, written whatever ``keep_checkpoint`` says; ``metrics.json``: the config
and the task), builds the job's task and model again from its config (on the CPU, in float64)
and prints the planner's matrix error (``models.matrix_error``): ``matrix_error`` and
``matrix_error_visited`` per run and their means over the kept runs with a 95% bootstrap
interval, the mean per action, the predecessor links the planner's sweeps can follow (against
the true columns'), and the units with the largest errors of the picture's run; beside them the
job's own errors on the real steps (``metrics.json``'s ``feature_rms`` and ``state_error``).

One run at a time: each run's task (its own random streams, ``first_run`` + the run), model
and true columns are built, measured and let go before the next, and the state file is read
as a memory map, a run's slice of it at a time, so the memory needed is that of one run's
``A x K x K`` matrices (the model's, its cache, the true columns, the planner's columns), not
of ``R`` of them: 25 runs of CartPole (625 units) or Acrobot (729) within 1 GB.

The picture (``--out``, default ``JOB_DIR/model_error.png``) is the job's ``images/model_error``
as of its end: the run's error felt over the task's state (``drawing.error_panel``). Over a
2-D state it is drawn whole; over a ``D > 2``-D state over the two axes ``--axes i,j`` names
(from 0), every other coordinate at the box's centre, and without ``--axes`` not at all (one
line says so). ``--no-picture`` draws none. A job on a task that cannot be stepped from any
state (Acrobot's observation is not its state) has no matrix error: one line says why, and the
rest (the links of the model's own matrix, the errors on the real steps) is printed as for any
job, without a picture.

What is wrong with the input (no ``metrics.json`` or ``model_state.pt``, a model or task class
that cannot be imported, a ``--run`` or ``--axes`` out of range) is one line on stderr and
status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mixfs_torch.analysis.sweeps import SweepError
from mixfs_torch.identity import label
from mixfs_torch.stats import bootstrap_ci


def build(what: str, cfg: Any, job_dir: Path, **kwargs: Any) -> Any:
    """``instantiate(cfg, **kwargs)`` of the job's ``what`` (``model``, ``task``); raises
    ``SweepError`` in one line where its class cannot be imported or built."""
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    from mixfs_torch.schema import CLASS

    target = OmegaConf.select(cfg, "_target_") if OmegaConf.is_config(cfg) else \
        cfg.get("_target_")
    if not CLASS.ok(target):
        raise SweepError(f"{job_dir}: the job's {what} class {target!r} cannot be imported "
                         f"({CLASS.explain(target)}): the inspection builds it again")
    try:
        return instantiate(cfg, **kwargs)
    except Exception as error:  # the class's own error, whatever it is, in one line
        cause = error.__cause__ or error
        raise SweepError(f"{job_dir}: the job's {what} {target} could not be built again: "
                         f"{type(cause).__name__}: {' '.join(str(cause).split())}") from None


def open_state(state_file: Path) -> dict[str, Any]:
    """``model_state.pt`` as a memory map: its tensors are read from the file only where
    sliced or copied (``weights_only``, as ``logging.load_checkpoint`` reads a checkpoint)."""
    return torch.load(state_file, map_location="cpu", mmap=True, weights_only=True)


def run_state(state_file: Path, run: int, runs: int) -> dict[str, torch.Tensor]:
    """The model's state dict of run ``run`` alone, each ``[R, ...]`` tensor's ``[run:run + 1]``
    copied out of a fresh memory map of the file (which is let go with it)."""
    model = open_state(state_file)["model"]
    return {k: v[run:run + 1].clone() if v.dim() and v.shape[0] == runs else v.clone()
            for k, v in model.items()}


def inspect(job_dir: str | Path) -> dict[str, Any]:
    """The job's matrix error, computed from what it kept, one run at a time: ``errors [R, A,
    K]`` and the summaries ``matrix_error`` and ``matrix_error_visited`` (``[R]`` each, None
    without a feature mass; all three None where the task cannot be stepped from any state,
    ``cannot`` saying why), ``predecessors`` (the links of each run's matrix, ``predecessors``;
    None without ``th2``), the job's ``task`` (its ``settings()``), ``features`` (its basis),
    ``runs_kept`` and ``metrics``. Raises ``SweepError`` (one line) where the job kept no model
    state, has no ``metrics.json``, or names a class that cannot be built again."""
    from omegaconf import OmegaConf

    from mixfs_torch.experiments.model_error import MODEL_STATE
    from mixfs_torch.features import NGnet
    from mixfs_torch.models.matrix_error import (
        cannot_step_from,
        column_errors,
        planner_columns,
        summaries,
        true_columns,
    )

    job_dir = Path(job_dir)
    metrics_file, state_file = job_dir / "metrics.json", job_dir / MODEL_STATE
    if not metrics_file.is_file():
        raise SweepError(f"{metrics_file}: missing; the model's error needs the job's config")
    if not state_file.is_file():
        raise SweepError(f"{state_file}: missing; a job of an agent with a model keeps it "
                         "(Q(0) has none, and jobs of earlier versions did not keep it)")
    try:
        metrics = json.loads(metrics_file.read_text())
        cfg = OmegaConf.create(metrics["config"])
        state = open_state(state_file)
    except (OSError, ValueError, KeyError, RuntimeError) as error:
        raise SweepError(f"{job_dir}: cannot be read: {type(error).__name__}: "
                         f"{' '.join(str(error).split())}") from None
    centres, covariances = state["centres"].double(), state["covariances"].double()
    mass = state.get("feature_mass")
    mass = None if mass is None else mass.double()
    runs_kept = list(state.get("runs_kept", range(centres.shape[0])))
    del state  # what is left of the map
    features = NGnet(centres, covariances)
    runs = features.runs
    task_cfg = OmegaConf.to_container(cfg.env, resolve=True)
    task_cfg.pop("features", None)
    th2 = (OmegaConf.to_container(cfg, resolve=True).get("planner") or {}).get("th2")

    def task_of(r: int):  # run r's task alone: its streams are those of run r in the job
        return build("task", task_cfg, job_dir, runs=1, seed=cfg.seed,
                     first_run=cfg.first_run + r, dtype=torch.float64, device="cpu",
                     _convert_="all")

    first = task_of(0)
    cannot = cannot_step_from(first)
    n_actions = first.n_actions
    errors = None if cannot else torch.empty(runs, n_actions, features.n_units,
                                             dtype=torch.float64)
    links = []
    for r in range(runs):
        one = NGnet(centres[r:r + 1], covariances[r:r + 1])
        model = build("model", cfg.model, job_dir, features=one, n_actions=n_actions)
        model.load_state_dict(run_state(state_file, r, runs))
        # the planner's view, computed once into this copy's own cache: the errors and the
        # links read it there
        model.transition_matrix(transposed=True)
        truth = None if cannot else true_columns(first if r == 0 else task_of(r), one)
        if truth is not None:
            errors[r] = column_errors(model, truth)[0]
        if th2 is not None:
            links.append(predecessors({"columns": planner_columns(model), "truth": truth,
                                       "th2": th2}))
        del model, truth
    plain, visited = (None, None) if cannot else summaries(errors, mass)
    found = None if th2 is None else {
        k: None if links[0][k] is None else torch.cat([part[k] for part in links])
        for k in links[0]}
    return {"errors": errors, "matrix_error": plain, "matrix_error_visited": visited,
            "cannot": cannot, "predecessors": found, "th2": th2, "task": first.settings(),
            "features": features, "runs_kept": runs_kept, "metrics": metrics}


def predecessors(found: dict[str, Any]) -> dict[str, torch.Tensor | None] | None:
    """What Dyna-MG's sweeps can reach through a matrix: the predecessor links of eq. (7),
    unit ``j`` a predecessor of unit ``i != j`` where ``max_a F_a[i, j] > th2`` (the planner's
    own test), counted per run (``links [R]``, the sum of ``|pred(i)|`` over ``i``) of the
    planner's ``columns`` beside those of the true columns (``truth``; ``true_links``), with
    the share of the true links the matrix has (``recall``) and of its own links that are true
    (``precision``); those three None without ``truth``. None for a planner without ``th2``."""
    th2 = found.get("th2")
    if th2 is None:
        return None

    def links(columns: torch.Tensor) -> torch.Tensor:
        # columns[r, a, j, i] = F_a[i, j], from j to i: the best action's, j != i
        best = columns.amax(dim=1)  # [R, K(j), K(i)]
        return (best > th2) & ~torch.eye(best.shape[-1], dtype=torch.bool)

    def count(where: torch.Tensor) -> torch.Tensor:
        return torch.count_nonzero(where, dim=(1, 2)).double()

    model = links(found["columns"])
    if found.get("truth") is None:
        return {"links": count(model), "true_links": None, "recall": None, "precision": None}
    truth = links(found["truth"])
    both, true_count = count(model & truth), count(truth)
    return {"links": count(model), "true_links": true_count,
            "recall": both / true_count.clamp(min=1),
            "precision": both / count(model).clamp(min=1)}


def _mean_ci(values, kept: list[int]) -> str:
    v = np.asarray(values, dtype=np.float64)[kept]
    v = v[np.isfinite(v)]
    if not v.size:
        return "none"
    lo, hi = bootstrap_ci(v)
    return f"{v.mean():.4f}  95% CI [{lo:.4f}, {hi:.4f}]"


def report(found: dict[str, Any], run: int, worst: int = 5) -> str:
    """The summaries as lines of text (``inspect``'s result; ``run``: the run whose largest
    errors are listed)."""
    errors, kept = found["errors"], found["runs_kept"]
    plain, visited = found["matrix_error"], found["matrix_error_visited"]
    metrics, features = found["metrics"], found["features"]
    agent = label({k: v for k, v in metrics["agent"].items() if k != "kernels"})
    runs, k, dims = features.centres.shape
    n_actions = None if errors is None else errors.shape[1]
    task = found["task"]
    name = task.get("env") if task.get("env") != "gym" else f"gym ({task.get('id')})"
    lines = [f"{agent} on {name}: {len(kept)} runs kept of {runs}, "
             + (f"{n_actions} actions x " if n_actions else "") + f"{k} units, a {dims}-D state"]
    if errors is None:
        lines.append(f"  matrix_error: none: {found['cannot']}")
    else:
        lines.append(f"  matrix_error (mean over units and actions of |F_a e_i - "
                     f"phi(T(c_i, a))|): {_mean_ci(plain, kept)}")
        if visited is not None:
            lines.append(f"  matrix_error_visited (weighted by the feature mass of the real "
                         f"steps): {_mean_ci(visited, kept)}")
    edges = found.get("predecessors")
    if edges is not None:
        line = (f"  predecessor links (max_a F_a[i, j] > th2 = {found['th2']:g}, j != i): "
                f"{float(edges['links'][kept].mean()):.1f} a run")
        if edges["true_links"] is not None:
            line += (f", against {float(edges['true_links'][kept].mean()):.1f} in the true "
                     f"columns; recall {float(edges['recall'][kept].mean()):.3f}, precision "
                     f"{float(edges['precision'][kept].mean()):.3f}")
        lines.append(line)
    own = metrics.get("model_errors") or {}
    for key, words in (("feature_rms", "the job's feature RMS on the real steps"),
                       ("state_error", "the job's state error on the real steps")):
        if own.get(key) is not None:  # one value per kept run, in runs_kept's order
            lines.append(f"  {key} ({words}): {_mean_ci(own[key], list(range(len(own[key]))))}")
    if errors is None:
        return "\n".join(lines)
    per_action = errors[kept].mean(dim=(0, 2)).tolist()
    lines.append("  per action (mean over kept runs and units): "
                 + ", ".join(f"{a}: {e:.4f}" for a, e in enumerate(per_action)))
    lines.append("  run  matrix_error  matrix_error_visited")
    for r in kept:
        v = "" if visited is None else f"{float(visited[r]):.4f}"
        lines.append(f"  {r:3d}  {float(plain[r]):12.4f}  {v:>20}")
    centres = features.centres[run]
    top = errors[run].flatten().topk(min(worst, n_actions * k))
    lines.append(f"  run {run}'s largest errors (unit, action, centre, error):")
    for e, flat in zip(top.values.tolist(), top.indices.tolist(), strict=True):
        a, i = divmod(flat, k)
        c = ", ".join(f"{x:.3f}" for x in centres[i].tolist())
        lines.append(f"    unit {i:3d}, action {a}, ({c}): {e:.4f}")
    return "\n".join(lines)


def picture(found: dict[str, Any], run: int, out: Path,
            axes: tuple[int, int] = (0, 1)) -> None:
    """The error picture of ``run`` over ``axes`` of the task's state (``drawing.error_panel``,
    every other coordinate at the box's centre) as a PNG."""
    from PIL import Image

    from mixfs_torch import drawing
    from mixfs_torch.features import NGnet

    features, task = found["features"], found["task"]
    one = NGnet(features.centres[run:run + 1], features.covariances[run:run + 1])
    plain, visited = found["matrix_error"], found["matrix_error_visited"]
    caption = f"matrix error {float(plain[run]):.4f}"
    if visited is not None:
        caption += f", weighted by the visits {float(visited[run]):.4f}"
    identity = {k: v for k, v in found["metrics"]["agent"].items() if k != "kernels"}
    agent = label(identity)
    if identity.get("update_rule") == "autograd":  # which autograd: its optimizer and lambda_x
        model = found["metrics"]["config"].get("model") or {}
        agent += f", {model.get('optimizer')}, lambda_x = {model.get('lambda_x'):g}"
    panel = drawing.error_panel(task, found["errors"][run], one, caption, axes=axes)
    low, high = drawing.state_box(task)
    centre = (low + high) / 2
    note = ", ".join(f"x{d + 1} = {centre[d]:.3g}" for d in range(len(low)) if d not in axes)
    episodes = found["metrics"]["config"]["episodes"]
    image = drawing.picture(task, panel, f"{agent}, run {run}, after {episodes} episodes",
                            drawing.ERROR_NAME, axes, note + " (the box's centre)" if note
                            else "")
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).save(out)


def axes_of(text: str, dims: int) -> tuple[int, int]:
    """``--axes i,j``: two distinct axes of a ``dims``-D state, from 0; raises ``ValueError``
    saying what is wrong."""
    try:
        i, j = (int(a) for a in text.split(","))
    except ValueError:
        raise ValueError(f"--axes takes two axes i,j, got {text!r}") from None
    if not (0 <= i < dims and 0 <= j < dims and i != j):
        raise ValueError(f"--axes takes two distinct axes in [0, {dims}) of the job's "
                         f"{dims}-D state, got {text!r}")
    return i, j


def fail(message: str) -> int:
    """``message`` as one line on stderr, and status 2."""
    print(f"{PROG}: {message}", file=sys.stderr)
    return 2


PROG = "python -m mixfs_torch.analysis.model_error"


def main(argv: list[str] | None = None) -> int:
    from mixfs_torch import drawing

    parser = argparse.ArgumentParser(
        prog=PROG,
        description="A finished job's transition matrix against its task: the planner's "
                    "matrix error per run (mean over units and actions, and weighted by the "
                    "feature mass of the real steps), and the error picture of one run.")
    parser.add_argument("job", type=Path, metavar="JOB_DIR", help="a control job's folder")
    parser.add_argument("--run", type=int, default=0,
                        help="the run of the picture and of the largest errors (default: 0)")
    parser.add_argument("--out", type=Path, metavar="OUT.png",
                        help="the picture (default: JOB_DIR/model_error.png)")
    parser.add_argument("--axes", metavar="I,J",
                        help="the picture over these two axes of the state, from 0, the others "
                             "at the box's centre (a state of more than 2 dimensions has no "
                             "picture without them)")
    parser.add_argument("--no-picture", action="store_true", help="the summaries alone")
    args = parser.parse_args(argv)
    try:  # what the arguments are checked against, before the work
        metrics = json.loads((args.job / "metrics.json").read_text())
        runs, task = int(metrics["config"]["runs"]), metrics.get("task") or {}
    except FileNotFoundError:
        return fail(f"{args.job / 'metrics.json'}: missing; the model's error needs the job's "
                    "config")
    except (OSError, ValueError, KeyError, TypeError) as error:
        return fail(f"{args.job / 'metrics.json'}: cannot be read: {type(error).__name__}: "
                    f"{error}")
    if not 0 <= args.run < runs:
        return fail(f"--run must be in [0, {runs}), the job's runs; got {args.run}")
    box = drawing.state_box(task)
    dims = None if box is None else len(box[0])
    axes = (0, 1)
    if args.axes is not None and dims is not None:
        try:
            axes = axes_of(args.axes, dims)
        except ValueError as error:
            return fail(str(error))
        if dims == 2 and axes != (0, 1):
            return fail(f"--axes {args.axes}: a 2-D state's picture is over its axes 0,1")
    try:
        found = inspect(args.job)
    except SweepError as error:
        return fail(str(error))
    print(report(found, args.run))
    if args.no_picture:
        return 0
    if found["errors"] is None:
        why_not = "the job has no matrix error to draw"
    elif box is None:
        why_not = "the job's task gives no state box to draw over"
    elif dims > 2 and args.axes is None:
        why_not = (f"the state is {dims}-D; --axes i,j draws the error over two of its axes, "
                   "the others at the box's centre")
    else:
        why_not = drawing.missing() and f"it needs {drawing.missing()}"
    if why_not:
        print(f"no picture: {why_not}")
        return 0
    out = args.out if args.out is not None else args.job / "model_error.png"
    picture(found, args.run, out, axes)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
