"""``model-error JOB_DIR``: a finished job's transition matrix against its task, afterwards."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from mixfs_torch.analysis import cli
from mixfs_torch.analysis.data import SweepError
from mixfs_torch.analysis.summaries import mean_ci
from mixfs_torch.identity import label

DESCRIPTION = (
    "A finished job's transition matrix against its task: the planner's matrix error per run "
    "(mean over units and actions, and weighted by the feature mass of the real steps), and "
    "the error picture of one run. The job's task and model are built again from its config, "
    "one run at a time; a state of more than 2 dimensions is drawn over --axes, or not at all.")


def build(what: str, cfg: Any, job_dir: Path, **kwargs: Any) -> Any:
    """``instantiate(cfg, **kwargs)`` of the job's ``what``; a ``SweepError`` where its class
    cannot be imported or built."""
    from hydra.utils import instantiate

    from mixfs_torch.schema import CLASS

    if not CLASS.ok(target := cfg.get("_target_")):
        raise SweepError(f"{job_dir}: the job's {what} class {target!r} cannot be imported "
                         f"({CLASS.explain(target)}): the inspection builds it again")
    try:
        return instantiate(cfg, **kwargs)
    except Exception as error:  # the class's own error, whatever it is, in one line
        cause = error.__cause__ or error
        raise SweepError(f"{job_dir}: the job's {what} {target} could not be built again: "
                         f"{type(cause).__name__}: {' '.join(str(cause).split())}") from None


def read_metrics(job_dir: Path) -> dict[str, Any]:
    """The job's ``metrics.json``, whose config says its runs; else a ``SweepError``."""
    file = Path(job_dir) / "metrics.json"
    try:
        metrics = json.loads(file.read_text())
        int(metrics["config"]["runs"])
    except FileNotFoundError:
        raise SweepError(f"{file}: missing; the model's error needs the job's config") from None
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise SweepError(f"{file}: cannot be read: {type(error).__name__}: {error}") from None
    if not isinstance(metrics.get("agent"), dict):  # an accuracy job's: no agent, no planner
        raise SweepError(f"{file}: no 'agent'; the model's error is a control job's")
    return metrics


def _mapped(state_file: Path) -> dict[str, Any]:
    """``model_state.pt`` as a memory map: a tensor is read from the file only where sliced."""
    import torch

    return torch.load(state_file, map_location="cpu", mmap=True, weights_only=True)


def inspect(job_dir: str | Path) -> dict[str, Any]:
    """The job's ``errors [R, A, K]``, ``matrix_error`` and ``matrix_error_visited`` (``[R]``;
    None where the task cannot be stepped from a state, ``cannot`` saying why), ``predecessors``,
    ``task``, ``features``, ``runs_kept`` and ``metrics``. Run by run, each run's model copied
    out of a fresh map of the file and let go before the next: one run's matrices in memory."""
    import torch
    from omegaconf import OmegaConf

    from mixfs_torch.experiments.model_error import MODEL_STATE
    from mixfs_torch.features import NGnet
    from mixfs_torch.models import matrix_error as me

    job_dir = Path(job_dir)
    metrics, state_file = read_metrics(job_dir), job_dir / MODEL_STATE
    if not state_file.is_file():
        raise SweepError(f"{state_file}: missing; a job of an agent with a model keeps it "
                         "(Q(0) has none, and jobs of earlier versions did not keep it)")
    try:
        cfg, state = OmegaConf.create(metrics["config"]), _mapped(state_file)
    except (OSError, ValueError, KeyError, RuntimeError) as error:
        raise SweepError(f"{job_dir}: cannot be read: {type(error).__name__}: "
                         f"{' '.join(str(error).split())}") from None
    features = NGnet(state["centres"].double(), state["covariances"].double())
    mass = None if state.get("feature_mass") is None else state["feature_mass"].double()
    runs, runs_kept = features.runs, list(state.get("runs_kept", range(features.runs)))
    del state  # what is left of the map
    task_cfg = OmegaConf.to_container(cfg.env, resolve=True)
    task_cfg.pop("features", None)
    th2 = (OmegaConf.to_container(cfg, resolve=True).get("planner") or {}).get("th2")
    tasks = (build("task", task_cfg, job_dir, runs=1, seed=cfg.seed, first_run=cfg.first_run + r,
                   dtype=torch.float64, device="cpu", _convert_="all") for r in range(runs))
    first = next(tasks)  # run r's task alone: its streams are those of run r in the job
    cannot = me.cannot_step_from(first)
    errors = None if cannot else torch.empty(runs, first.n_actions, features.n_units,
                                             dtype=torch.float64)
    links = []
    for r in range(runs):
        one = NGnet(features.centres[r:r + 1], features.covariances[r:r + 1])
        model = build("model", cfg.model, job_dir, features=one, n_actions=first.n_actions)
        model.load_state_dict({k: v[r:r + 1].clone() if v.dim() and v.shape[0] == runs
                               else v.clone() for k, v in _mapped(state_file)["model"].items()})
        model.transition_matrix(transposed=True)  # into its cache, where both reads find it
        truth = None if cannot else me.true_columns(first if r == 0 else next(tasks), one)
        if truth is not None:
            errors[r] = me.column_errors(model, truth)[0]
        if th2 is not None:
            links.append(predecessors(me.planner_columns(model), truth, th2))
        del model, truth
    plain, visited = (None, None) if cannot else me.summaries(errors, mass)
    found = None if th2 is None else {
        k: None if links[0][k] is None else torch.cat([part[k] for part in links])
        for k in links[0]}
    return {"errors": errors, "matrix_error": plain, "matrix_error_visited": visited,
            "cannot": cannot, "predecessors": found, "th2": th2, "task": first.settings(),
            "features": features, "runs_kept": runs_kept, "metrics": metrics}


def predecessors(columns, truth, th2: float | None) -> dict[str, Any] | None:
    """The links Dyna-MG's sweeps follow in the planner's ``columns [R, A, K, K]``, ``j`` a
    predecessor of ``i != j`` where ``max_a F_a[i, j] > th2`` (eq. 7): ``links [R]``, and
    against ``truth``'s links (None without it) ``true_links``, ``recall`` and ``precision``."""
    if th2 is None:
        return None

    def linked(c):  # c[r, a, j, i] = F_a[i, j], from j to i, by its best action; j != i
        found = c.amax(dim=1) > th2
        found.diagonal(dim1=-2, dim2=-1).fill_(False)
        return found

    def count(where):
        return where.sum(dim=(1, 2)).double()

    model = linked(columns)
    found = {"links": count(model), "true_links": None, "recall": None, "precision": None}
    if truth is not None:
        true = linked(truth)
        both, found["true_links"] = count(model & true), count(true)
        found["recall"] = both / found["true_links"].clamp(min=1)
        found["precision"] = both / found["links"].clamp(min=1)
    return found


def _mean_ci(values) -> str:
    """``mean  95% CI [lo, hi]`` of the finite ``values``; ``none`` without any."""
    v = np.asarray(values, dtype=np.float64)
    if not (v := v[np.isfinite(v)]).size:
        return "none"
    mean, lo, hi = mean_ci(v)
    return f"{mean:.4f}  95% CI [{lo:.4f}, {hi:.4f}]"


def report(found: dict[str, Any], run: int, worst: int = 5) -> str:
    """``inspect``'s result as lines of text, with the ``worst`` largest errors of ``run``."""
    errors, kept, task = found["errors"], found["runs_kept"], found["task"]
    plain, visited = found["matrix_error"], found["matrix_error_visited"]
    metrics, features, edges = found["metrics"], found["features"], found["predecessors"]
    runs, k, dims = features.centres.shape
    name = task.get("env") if task.get("env") != "gym" else f"gym ({task.get('id')})"
    lines = [f"{agent(metrics, False)} on {name}: {len(kept)} runs kept of {runs}, "
             + ("" if errors is None else f"{errors.shape[1]} actions x ")
             + f"{k} units, a {dims}-D state"]
    if errors is None:
        lines.append(f"  matrix_error: none: {found['cannot']}")
    else:
        lines.append("  matrix_error (mean over units and actions of |F_a e_i - "
                     f"phi(T(c_i, a))|): {_mean_ci(plain[kept])}")
    if visited is not None:
        lines.append("  matrix_error_visited (weighted by the feature mass of the real steps): "
                     f"{_mean_ci(visited[kept])}")
    if edges is not None:
        mean = {key: None if v is None else float(v[kept].mean()) for key, v in edges.items()}
        lines.append(f"  predecessor links (max_a F_a[i, j] > th2 = {found['th2']:g}, j != i): "
                     f"{mean['links']:.1f} a run" + ("" if mean["true_links"] is None else
                     f", against {mean['true_links']:.1f} in the true columns; recall "
                     f"{mean['recall']:.3f}, precision {mean['precision']:.3f}"))
    own = metrics.get("model_errors") or {}
    for key, words in (("feature_rms", "feature RMS"), ("state_error", "state error")):
        if own.get(key) is not None:  # one value per kept run
            lines.append(f"  {key} (the job's {words} on the real steps): {_mean_ci(own[key])}")
    if errors is None:
        return "\n".join(lines)
    lines.append("  per action (mean over kept runs and units): " + ", ".join(
        f"{a}: {e:.4f}" for a, e in enumerate(errors[kept].mean(dim=(0, 2)).tolist())))
    lines.append("  run  matrix_error  matrix_error_visited")
    lines += [f"  {r:3d}  {float(plain[r]):12.4f}  "
              + ("" if visited is None else f"{float(visited[r]):.4f}").rjust(20) for r in kept]
    lines.append(f"  run {run}'s largest errors (unit, action, centre, error):")
    top = errors[run].flatten().topk(min(worst, errors[run].numel()))
    for e, flat in zip(top.values.tolist(), top.indices.tolist(), strict=True):
        a, i = divmod(flat, k)
        centre = ", ".join(f"{x:.3f}" for x in features.centres[run, i].tolist())
        lines.append(f"    unit {i:3d}, action {a}, ({centre}): {e:.4f}")
    return "\n".join(lines)


def agent(metrics: dict[str, Any], rule: bool = True) -> str:
    """The job's agent's label; with ``rule``, an autograd rule's ``autograd``."""
    identity = {k: v for k, v in metrics["agent"].items() if k != "kernels"}
    if rule and identity.get("update_rule") == "autograd":
        return f"{label(identity)}, {autograd(metrics['config'])}"
    return label(identity)


def autograd(config: dict[str, Any]) -> str:
    """``adam, lambda_x = 1``: what tells an autograd rule's variants apart."""
    model = config.get("model") or {}
    return f"{model.get('optimizer')}, lambda_x = {model.get('lambda_x'):g}"


def picture(found: dict[str, Any], run: int, out: Path, axes: tuple[int, int] = (0, 1)) -> None:
    """The error picture of ``run`` over ``axes`` of the task's state as a PNG
    (``drawing.error_panel``; every other coordinate at the box's centre)."""
    from PIL import Image

    from mixfs_torch import drawing
    from mixfs_torch.features import NGnet

    features, task, visited = found["features"], found["task"], found["matrix_error_visited"]
    one = NGnet(features.centres[run:run + 1], features.covariances[run:run + 1])
    caption = f"matrix error {float(found['matrix_error'][run]):.4f}" + (
        "" if visited is None else f", weighted by the visits {float(visited[run]):.4f}")
    panel = drawing.error_panel(task, found["errors"][run], one, caption, axes=axes)
    low, high = drawing.state_box(task)
    note = ", ".join(f"x{d + 1} = {(low[d] + high[d]) / 2:.3g}" for d in range(len(low))
                     if d not in axes)
    image = drawing.picture(task, panel, f"{agent(found['metrics'])}, run {run}, after "
                            f"{found['metrics']['config']['episodes']} episodes",
                            drawing.ERROR_NAME, axes, note and note + " (the box's centre)")
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).save(out)


def add_arguments(parser) -> None:
    parser.add_argument("job", type=Path, metavar="JOB_DIR", help="a control job's folder")
    parser.add_argument("--run", type=int, default=0, metavar="RUN",
                        help="the run of the picture and of the largest errors (default: 0)")
    parser.add_argument("--out", type=Path, metavar="OUT.png",
                        help="the picture (default: JOB_DIR/model_error.png)")
    parser.add_argument("--axes", metavar="I,J",
                        help="the picture over these two axes of the state, from 0, the others "
                             "at the box's centre (a state of more than 2 dimensions has no "
                             "picture without them)")
    parser.add_argument("--no-picture", action="store_true", help="the summaries alone")


def run(args) -> None:
    from mixfs_torch import drawing

    metrics = read_metrics(args.job)  # what the options are checked against, before the work
    runs, box = int(metrics["config"]["runs"]), drawing.state_box(metrics.get("task") or {})
    if not 0 <= args.run < runs:
        raise SweepError(f"--run must be in [0, {runs}), the job's runs; got {args.run}")
    dims, axes = None if box is None else len(box[0]), (0, 1)
    if args.axes is not None and dims is not None:
        try:
            i, j = axes = tuple(int(a) for a in args.axes.split(","))
        except ValueError:
            raise SweepError(f"--axes takes two axes i,j, got {args.axes!r}") from None
        if not (0 <= i < dims and 0 <= j < dims and i != j):
            raise SweepError(f"--axes takes two distinct axes in [0, {dims}) of the job's "
                             f"{dims}-D state, got {args.axes!r}")
        if dims == 2 and axes != (0, 1):
            raise SweepError(f"--axes {args.axes}: a 2-D state's picture is over its axes 0,1")
    found = inspect(args.job)
    print(report(found, args.run))
    if args.no_picture:
        return
    why_not = ("the job has no matrix error to draw" if found["errors"] is None
               else "the job's task gives no state box to draw over" if box is None
               else f"the state is {dims}-D; --axes i,j draws the error over two of its axes, "
               "the others at the box's centre" if dims > 2 and args.axes is None
               else drawing.missing() and f"it needs {drawing.missing()}")
    if why_not:
        print(f"no picture: {why_not}")
        return
    out = args.out if args.out is not None else args.job / "model_error.png"
    picture(found, args.run, out, axes)
    print(f"wrote {out}")


main = cli.alias("model-error")

if __name__ == "__main__":
    sys.exit(main())
