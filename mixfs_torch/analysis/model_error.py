"""A finished job's transition matrix against its task, inspected afterwards.

    python -m mixfs_torch.analysis.model_error outputs/navigate/2026-01-01/12-00-00
    python -m mixfs_torch.analysis.model_error JOB_DIR --run 3 --out run3_error.png

It reads what the job kept (``model_state.pt``: the dynamics model's parameters, the feature
mass and the basis, written whatever ``keep_checkpoint`` says; ``metrics.json``: the config
and the task), builds the job's task and model again from its config (on the CPU, in float64),
and prints the planner's matrix error (``models.matrix_error``): ``matrix_error`` and
``matrix_error_visited`` per run and their means over the kept runs with a 95% bootstrap
interval, the mean per action, and the units with the largest errors of the picture's run.
It writes the error picture, the job's ``images/model_error`` as of its end (``--out``,
default ``JOB_DIR/model_error.png``): the run's per-unit error over the task's 2-D state. A
job on a task that cannot be stepped from any state has no matrix error: the command says so
and exits with status 1.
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


def inspect(job_dir: str | Path) -> dict[str, Any]:
    """The job's matrix error, computed from what it kept: ``errors [R, A, K]``, the summaries
    ``matrix_error`` and ``matrix_error_visited`` (``[R]`` each, None without a feature mass),
    the job's ``task`` (its ``settings()``), ``features`` (its basis), ``runs_kept`` and
    ``metrics``. Raises ``SweepError`` where the job kept no model state or has no
    ``metrics.json``, and ``ValueError`` where its task cannot be stepped from any state."""
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    from mixfs_torch.experiments.model_error import MODEL_STATE
    from mixfs_torch.features import NGnet
    from mixfs_torch.logging import load_checkpoint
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
    metrics = json.loads(metrics_file.read_text())
    state = load_checkpoint(state_file, map_location="cpu")
    cfg = OmegaConf.create(metrics["config"])
    features = NGnet(state["centres"].double(), state["covariances"].double())
    runs = features.runs
    task_cfg = OmegaConf.to_container(cfg.env, resolve=True)
    task_cfg.pop("features", None)
    task = instantiate(task_cfg, runs=runs, seed=cfg.seed, first_run=cfg.first_run,
                       dtype=torch.float64, device="cpu", _convert_="all")
    reason = cannot_step_from(task)
    if reason is not None:
        raise ValueError(f"{job_dir}: no matrix error: {reason}")
    model = instantiate(cfg.model, features=features, n_actions=task.n_actions)
    model.load_state_dict(state["model"])
    mass = state.get("feature_mass")
    truth = true_columns(task, features)
    errors = column_errors(model, truth)
    plain, visited = summaries(errors, None if mass is None else mass.double())
    th2 = (OmegaConf.to_container(cfg, resolve=True).get("planner") or {}).get("th2")
    return {"errors": errors, "matrix_error": plain, "matrix_error_visited": visited,
            "columns": planner_columns(model), "truth": truth, "th2": th2,
            "task": task.settings(), "features": features,
            "runs_kept": state.get("runs_kept", list(range(runs))), "metrics": metrics}


def predecessors(found: dict[str, Any]) -> dict[str, torch.Tensor] | None:
    """What Dyna-MG's sweeps can reach through the job's matrix: the predecessor links of eq.
    (7), unit ``j`` a predecessor of unit ``i != j`` where ``max_a F_a[i, j] > th2`` (the
    planner's own test), counted per run (``links [R]``, the sum of ``|pred(i)|`` over ``i``)
    beside those of the true columns (``true_links``), with the share of the true links the
    matrix has (``recall``) and of its own links that are true (``precision``). None for a
    planner without ``th2``."""
    th2 = found.get("th2")
    if th2 is None:
        return None

    def links(columns: torch.Tensor) -> torch.Tensor:
        # columns[r, a, j, i] = F_a[i, j], from j to i: the best action's, j != i
        best = columns.amax(dim=1)  # [R, K(j), K(i)]
        return (best > th2) & ~torch.eye(best.shape[-1], dtype=torch.bool)

    model, truth = links(found["columns"]), links(found["truth"])
    both = (model & truth).sum(dim=(1, 2)).double()
    count, true_count = model.sum(dim=(1, 2)).double(), truth.sum(dim=(1, 2)).double()
    return {"links": count, "true_links": true_count, "recall": both / true_count.clamp(min=1),
            "precision": both / count.clamp(min=1)}


def _mean_ci(values: torch.Tensor, kept: list[int]) -> str:
    v = values.double()[kept].numpy()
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
    metrics = found["metrics"]
    agent = label({k: v for k, v in metrics["agent"].items() if k != "kernels"})
    runs, n_actions, k = errors.shape
    lines = [f"{agent} on {found['task'].get('env')}: {len(kept)} runs kept of {runs}, "
             f"{n_actions} actions x {k} units",
             f"  matrix_error (mean over units and actions of |F_a e_i - phi(T(c_i, a))|): "
             f"{_mean_ci(plain, kept)}"]
    if visited is not None:
        lines.append(f"  matrix_error_visited (weighted by the feature mass of the real steps): "
                     f"{_mean_ci(visited, kept)}")
    edges = predecessors(found)
    if edges is not None:
        lines.append(f"  predecessor links (max_a F_a[i, j] > th2 = {found['th2']:g}, j != i): "
                     f"{float(edges['links'][kept].mean()):.1f} a run, against "
                     f"{float(edges['true_links'][kept].mean()):.1f} in the true columns; "
                     f"recall {float(edges['recall'][kept].mean()):.3f}, precision "
                     f"{float(edges['precision'][kept].mean()):.3f}")
    per_action = errors[kept].mean(dim=(0, 2)).tolist()
    lines.append("  per action (mean over kept runs and units): "
                 + ", ".join(f"{a}: {e:.4f}" for a, e in enumerate(per_action)))
    lines.append("  run  matrix_error  matrix_error_visited")
    for r in kept:
        v = "" if visited is None else f"{float(visited[r]):.4f}"
        lines.append(f"  {r:3d}  {float(plain[r]):12.4f}  {v:>20}")
    centres = found["features"].centres[run]
    top = errors[run].flatten().topk(min(worst, n_actions * k))
    lines.append(f"  run {run}'s largest errors (unit, action, centre, error):")
    for e, flat in zip(top.values.tolist(), top.indices.tolist(), strict=True):
        a, i = divmod(flat, k)
        c = ", ".join(f"{x:.3f}" for x in centres[i].tolist())
        lines.append(f"    unit {i:3d}, action {a}, ({c}): {e:.4f}")
    return "\n".join(lines)


def picture(found: dict[str, Any], run: int, out: Path) -> None:
    """The error picture of ``run`` (``experiments.model_error.error_panel``) as a PNG."""
    from PIL import Image

    from mixfs_torch.experiments import raster
    from mixfs_torch.experiments.model_error import ERROR_LABEL, error_panel
    from mixfs_torch.features import NGnet

    features = found["features"]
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
    panel = error_panel(found["task"], found["errors"][run], one, caption)
    episodes = found["metrics"]["config"]["episodes"]
    image = raster.Frame(found["task"], bar_label=ERROR_LABEL).draw(
        panel, f"{agent}, run {run}, after {episodes} episodes")
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).save(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m mixfs_torch.analysis.model_error",
        description="A finished job's transition matrix against its task: the planner's "
                    "matrix error per run (mean over units and actions, and weighted by the "
                    "feature mass of the real steps), and the error picture of one run.")
    parser.add_argument("job", type=Path, metavar="JOB_DIR", help="a control job's folder")
    parser.add_argument("--run", type=int, default=0,
                        help="the run of the picture and of the largest errors (default: 0)")
    parser.add_argument("--out", type=Path, metavar="OUT.png",
                        help="the picture (default: JOB_DIR/model_error.png)")
    args = parser.parse_args(argv)
    try:
        found = inspect(args.job)
    except (SweepError, ValueError) as err:
        print(err, file=sys.stderr)
        return 1
    if not 0 <= args.run < found["errors"].shape[0]:
        parser.error(f"--run must be in [0, {found['errors'].shape[0]}), got {args.run}")
    print(report(found, args.run))
    out = args.out if args.out is not None else args.job / "model_error.png"
    from mixfs_torch.experiments import raster

    lacking = raster.missing()
    if lacking is not None:
        print(f"no picture: it needs {lacking}", file=sys.stderr)
        return 0
    picture(found, args.run, out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
