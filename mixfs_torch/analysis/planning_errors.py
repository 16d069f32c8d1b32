"""Which of a model's errors predicts how well Dyna-MG plans with it.

    python -m mixfs_torch.navigate -m experiment=fig4 hydra.sweep.dir=outputs/multirun/fig4
    python -m mixfs_torch.navigate -m experiment=ablation_autograd reward_sources=false,true \\
        hydra.sweep.dir=outputs/multirun/abl_autograd_nav                 # fig5 alike
    python -m mixfs_torch.analysis.planning_errors outputs/multirun/fig4 outputs/multirun/fig5 \\
        outputs/multirun/abl_autograd_nav --out outputs/planning_errors.png

Every finished control job with a model is a variant (its agent, and for the autograd rule its
optimizer and ``model.lambda_x``), with and without reward sources apart. Each run has an AUC
(its mean return over all episodes) and four errors of its model at the end
(``metrics.json``'s ``model_errors``): ``feature_rms`` and ``state_error``, on the real
transitions, and ``matrix_error`` and ``matrix_error_visited``, of the planner's transition
matrix against the task (``models.matrix_error``). Two sets of variants: the update rules of
MixFS (the two-step rule and every autograd variant), and Simple against MixFS (two-step).

For each set, each error and each setting of reward sources, Spearman's rank correlation of
the error with the AUC (a lower error going with a higher AUC is a negative rho):

- over variants: of the variants' mean error and mean AUC (a point per variant);
- over runs: of every run of every variant, pooled;
- within variants: the mean over variants of the correlation among each variant's own runs
  (whether the error tells a variant's better runs from its worse ones).

Each with a 95% percentile-bootstrap interval (2000 resamples of the points, seeded), the
within-variants one resampling the runs inside each variant. The table is Markdown on stdout;
``--out`` draws a scatter per error and setting: each run a small point, each variant's mean a
large one, in the variant's colour. ``--structure`` adds what Dyna-MG's sweeps can reach
through each job's final matrix (``analysis.model_error.predecessors``): its predecessor links
``max_a F_a[i, j] > th2`` (eq. 7), how many, and their recall and precision against the true
columns', as further rows of both tables and a fifth column of scatters.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from mixfs_torch.analysis import data, style
from mixfs_torch.identity import PARTS, model_label, of_package

log = logging.getLogger(__name__)

ERRORS = ("feature_rms", "state_error", "matrix_error", "matrix_error_visited")
ERROR_NAMES = {"feature_rms": "feature RMS (real steps)",
               "state_error": "state error |x' - x~'| (real steps)",
               "matrix_error": "matrix error (every unit)",
               "matrix_error_visited": "matrix error (weighted by visits)",
               "predecessor_links": "predecessor links (max_a F_a[i, j] > th2)"}
RULES_SET, MODELS_SET = "MixFS update rules", "Simple vs MixFS"
RESAMPLES = 2000


def variant_name(identity: dict, config: dict) -> str:
    """``two-step``, ``autograd, adam, lambda_x = 1``, ``Simple``: the variant of a job; a
    model or planner class from outside the package is a variant of its own, named first by
    its import path (``my_models.ClipMixFS: MixFS, two-step``), never pooled with the
    package's."""
    own = [identity[f"{part}_class"] for part in PARTS
           if not of_package(identity.get(f"{part}_class"))]
    if own:
        as_package = {**identity, **{f"{part}_class": None for part in PARTS}}
        return f"{', '.join(own)}: {variant_name(as_package, config)}"
    if identity.get("model") != "mixfs":
        return model_label(identity.get("model"), identity.get("update_rule"))
    if identity.get("update_rule") != "autograd":
        return "MixFS, two-step"
    model = config.get("model") or {}
    return f"MixFS, autograd, {model.get('optimizer')}, lambda_x = {model.get('lambda_x'):g}"


STRUCTURE = ("predecessor_links", "predecessor_recall", "predecessor_precision")


def runs_frame(paths: Sequence[str | Path], structure: bool = False) -> pd.DataFrame:
    """One row per run of every finished control job with a model: ``variant``, ``model``,
    ``update_rule``, ``reward_sources``, ``job``, ``run``, ``auc`` and the four errors; with
    ``structure``, also the predecessor links of the job's final matrix
    (``analysis.model_error.predecessors``, from its ``model_state.pt``). Raises ``SweepError``
    where no job has what the rows need, and with ``structure`` at a job without them (a
    planner without ``th2``, Dyna-Random's; a task that cannot be stepped from any state)."""
    from mixfs_torch.analysis import model_error

    rows = []
    for job in data.read(list(paths)).jobs:
        if job.status != data.COMPLETE or job.metrics is None or job.kind != data.NAVIGATION:
            continue
        errors = job.metrics.get("model_errors")
        if not errors:
            continue  # Q(0): no model
        # Simple has no state part, so no state error: NaN, left out of that error's numbers
        missing = [e for e in ERRORS if e != "state_error" and errors.get(e) is None]
        if missing:
            log.warning("%s: no %s; left out", job.file, ", ".join(missing))
            continue
        identity = job.identity
        name = variant_name(identity, job.config)
        extra: dict[str, list[float]] = {}
        if structure:
            found = model_error.inspect(job.path)
            edges = found["predecessors"]
            if edges is None or edges["recall"] is None:
                why = (f"its planner ({identity.get('planner')}) has no th2" if edges is None
                       else f"its task has no true columns ({found['cannot']})")
                raise data.SweepError(f"{job.path}: --structure counts Dyna-MG's predecessor "
                                      f"links (max_a F_a[i, j] > th2) against the true "
                                      f"columns'; {why}")
            extra = {key: edges[part][found["runs_kept"]].tolist() for key, part in
                     zip(STRUCTURE, ("links", "recall", "precision"), strict=True)}
        for n, (run, returns) in enumerate(zip(job.metrics["runs_kept"], job.metrics["returns"],
                                               strict=True)):
            rows.append({"variant": name, "model": identity.get("model"),
                         "update_rule": identity.get("update_rule"),
                         "reward_sources": bool(identity.get("reward_sources")),
                         "job": job.id, "run": run, "auc": float(np.mean(returns)),
                         **{e: float("nan") if errors.get(e) is None else float(errors[e][n])
                            for e in ERRORS},
                         **{key: values[n] for key, values in extra.items()}})
    if not rows:
        raise data.SweepError("no complete job of an agent with a model and its matrix errors")
    return pd.DataFrame(rows)


def ranks(x: np.ndarray) -> np.ndarray:
    """The ranks of each row of ``x [..., n]`` from 0, tied values sharing their mean rank."""
    below = (x[..., :, None] > x[..., None, :]).sum(-1)
    ties = (x[..., :, None] == x[..., None, :]).sum(-1)
    return below + (ties - 1) / 2


def spearman(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Spearman's rho of each row of ``x, y [..., n]``: Pearson's correlation of the ranks
    (ties: their mean rank); NaN where a row's ranks are all equal."""
    rx, ry = ranks(x), ranks(y)
    rx, ry = rx - rx.mean(-1, keepdims=True), ry - ry.mean(-1, keepdims=True)
    norm = np.sqrt((rx * rx).sum(-1) * (ry * ry).sum(-1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(norm > 0, (rx * ry).sum(-1) / np.where(norm > 0, norm, 1), np.nan)


def _interval(values: np.ndarray) -> tuple[float, float]:
    v = np.asarray(values)
    v = v[np.isfinite(v)]
    return (float("nan"), float("nan")) if not v.size else \
        (float(np.percentile(v, 2.5)), float(np.percentile(v, 97.5)))


def _nanmean(rows: np.ndarray) -> np.ndarray:
    """The mean of each row's finite values, NaN for a row without any (a variant whose runs
    all tie)."""
    finite = np.isfinite(rows)
    count = finite.sum(-1)
    total = np.where(finite, rows, 0.0).sum(-1)
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def correlations(frame: pd.DataFrame, error: str, seed: int = 0) -> dict[str, tuple]:
    """``{"variants", "runs", "within"}``: each ``(rho, lo, hi, n)`` of ``error`` with the AUC
    over ``frame``'s runs (one set of variants, one setting of reward sources)."""
    rng = np.random.default_rng(seed)
    frame = frame[np.isfinite(frame[error])]
    means = frame.groupby("variant")[[error, "auc"]].mean()
    out = {}
    for name, table in (("variants", means), ("runs", frame)):
        x, y = table[error].to_numpy(), table["auc"].to_numpy()
        i = rng.integers(0, len(x), (RESAMPLES, len(x)))
        out[name] = (float(spearman(x, y)), *_interval(spearman(x[i], y[i])), len(x))
    groups = [(g[error].to_numpy(), g["auc"].to_numpy()) for _, g in frame.groupby("variant")]
    rhos = np.array([[spearman(x, y) for x, y in groups]])
    boot = []
    for x, y in groups:
        i = rng.integers(0, len(x), (RESAMPLES, len(x)))
        boot.append(spearman(x[i], y[i]))
    within = _nanmean(np.stack(boot, axis=1))  # [RESAMPLES]
    out["within"] = (float(_nanmean(rhos)[0]), *_interval(within), len(groups))
    return out


def sets(frame: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """The two sets of variants: MixFS's update rules, and Simple against two-step MixFS."""
    mixfs = frame[frame.model == "mixfs"]
    simple_vs = frame[(frame.model == "simple")
                      | ((frame.model == "mixfs") & (frame.update_rule == "two_step"))]
    return {RULES_SET: mixfs, MODELS_SET: simple_vs}


def _rho(value: tuple) -> str:
    rho, lo, hi, _ = value
    return "" if not np.isfinite(rho) else f"{rho:+.2f} [{lo:+.2f}, {hi:+.2f}]"


def tables(frame: pd.DataFrame) -> str:
    """The variants' means, and the rank correlations of each error with the AUC."""
    out = []
    shown = [*ERRORS, *(k for k in STRUCTURE if k in frame)]
    means = (frame.groupby(["reward_sources", "variant"])[["auc", *shown]].mean()
             .reset_index().sort_values(["reward_sources", "auc"], ascending=[True, False]))
    rows = [["yes" if r.reward_sources else "no", r.variant, f"{r.auc:.4f}",
             *("" if np.isnan(getattr(r, e)) else f"{getattr(r, e):.4f}" for e in shown)]
            for r in means.itertuples()]
    out.append(style.markdown_table(["reward sources", "variant", "AUC", *shown], rows,
                                    right=set(range(2, 3 + len(shown)))))
    rows = []
    for name, part in sets(frame).items():
        for sources, sub in part.groupby("reward_sources"):
            if sub.variant.nunique() < 2:
                continue
            for error in [*ERRORS, *(k for k in STRUCTURE if k in frame)]:
                if sub[error].isna().any():
                    continue  # Simple's state error
                c = correlations(sub, error)
                rows.append([name, "yes" if sources else "no", error,
                             f"{_rho(c['variants'])} (n = {c['variants'][3]})",
                             f"{_rho(c['runs'])} (n = {c['runs'][3]})", _rho(c["within"])])
    out.append(style.markdown_table(["variants", "reward sources", "error",
                                     "rho over variants", "rho over runs",
                                     "rho within variants"], rows))
    return "\n\n".join(out)


def plot(frame: pd.DataFrame, out: Path) -> None:
    """A scatter of the AUC against each error (columns; with ``--structure`` also the
    predecessor links), without and with reward sources
    (rows): each run a small point, each variant's mean a large one; the title gives Spearman's
    rho over MixFS's update rules (variants and runs)."""
    style.use_agg()
    import matplotlib.pyplot as plt

    names = sorted(frame.variant.unique(), key=lambda v: (not v.startswith("Simple"),
                                                          "two-step" not in v, v))
    colours = {v: plt.get_cmap("tab10")(n % 10) for n, v in enumerate(names)}
    settings = sorted(frame.reward_sources.unique())
    shown = [*ERRORS, *(["predecessor_links"] if "predecessor_links" in frame else [])]
    fig, axes = plt.subplots(len(settings), len(shown), figsize=(4.0 * len(shown),
                                                                  3.4 * len(settings) + 1.0),
                             layout="constrained", squeeze=False)
    try:
        for row, sources in zip(axes, settings, strict=True):
            sub = frame[frame.reward_sources == sources]
            rules = sets(sub)[RULES_SET]
            for ax, error in zip(row, shown, strict=True):
                for v in names:
                    part = sub[sub.variant == v]
                    if part.empty:
                        continue
                    marker = "s" if v.startswith("Simple") else "o"
                    ax.scatter(part[error], part.auc, s=8, alpha=0.35, color=colours[v],
                               marker=marker, linewidths=0)
                    ax.scatter(part[error].mean(), part.auc.mean(), s=70, color=colours[v],
                               marker=marker, edgecolors="black", linewidths=0.8, label=v,
                               zorder=3)
                if rules.variant.nunique() > 1:
                    c = correlations(rules, error)
                    ax.set_title(f"rho: variants {c['variants'][0]:+.2f}, runs "
                                 f"{c['runs'][0]:+.2f}", fontsize=9)
                if error == "state_error":  # from 0.02 (two-step) to 2 (plain autograd)
                    ax.set_xscale("log")
                ax.set_xlabel(ERROR_NAMES[error])
                ax.set_ylabel(f"AUC ({'with' if sources else 'no'} reward sources)")
                ax.grid(alpha=0.3)
        handles, labels = axes[0, 0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncols=4, fontsize=8)
        fig.suptitle("Which model error predicts planning (Dyna-MG in the maze, 25 runs a "
                     "variant; large: the variant's mean; rho: Spearman over MixFS's update "
                     "rules)", fontsize=10)
        fig.savefig(out, dpi=style.DPI)
    finally:
        plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m mixfs_torch.analysis.planning_errors",
        description="Which of a model's errors predicts planning: Spearman's rank correlation "
                    "of each error (feature RMS, state error, matrix error, matrix error "
                    "weighted by visits) with the AUC, over variants, over runs and within "
                    "variants, for MixFS's update rules and for Simple against MixFS.")
    parser.add_argument("dirs", nargs="+", metavar="MULTIRUN_DIR",
                        help="sweep (or job) directories of control jobs")
    parser.add_argument("--out", type=Path, metavar="OUT.png", help="also draw the scatters")
    parser.add_argument("--structure", action="store_true",
                        help="also the predecessor links of each job's final matrix (max_a "
                             "F_a[i, j] > th2: how many, and their recall and precision against "
                             "the true columns'), read from its model_state.pt")
    args = parser.parse_args(argv)
    try:
        frame = runs_frame(args.dirs, structure=args.structure)
    except data.SweepError as error:  # one line, not a traceback
        print(f"{parser.prog}: {error}", file=sys.stderr)
        return 2
    print(tables(frame))
    if args.out is not None:
        plot(frame, args.out)
        print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
