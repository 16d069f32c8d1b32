"""``planning-errors MULTIRUN_DIR ...``: which of a model's errors predicts how well Dyna-MG
plans with it, each error's rank correlation with the runs' AUC."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mixfs_torch.analysis import cli, data, model_error, style, sweeps
from mixfs_torch.analysis.summaries import spearman
from mixfs_torch.identity import PARTS, model_label, of_package, short

if TYPE_CHECKING:
    import pandas as pd

DESCRIPTION = (
    "Which of a model's errors predicts planning: Spearman's rank correlation of each error "
    "(feature RMS, state error, matrix error, matrix error weighted by visits) with the AUC, "
    "over variants, over runs and within variants, for MixFS's update rules and for Simple "
    "against MixFS. A variant is an agent, the autograd rule's with its optimizer and "
    "model.lambda_x, with and without reward sources apart; a run's AUC is its mean return; "
    "each rho has a 95% percentile-bootstrap interval (2000 resamples of the points, seeded).")
ERRORS = ("feature_rms", "state_error", "matrix_error", "matrix_error_visited")
STRUCTURE = ("predecessor_links", "predecessor_recall", "predecessor_precision")
ERROR_NAMES = {"feature_rms": "feature RMS (real steps)",
               "state_error": "state error |x' - x~'| (real steps)",
               "matrix_error": "matrix error (every unit)",
               "matrix_error_visited": "matrix error (weighted by visits)",
               "predecessor_links": "predecessor links (max_a F_a[i, j] > th2)"}
RULES_SET, MODELS_SET = "MixFS update rules", "Simple vs MixFS"
RESAMPLES = 2000


def variant_name(identity: dict, config: dict) -> str:
    """``MixFS, two-step``, ``MixFS, autograd, adam, lambda_x = 1``, ``Simple``: a job's
    variant; a class from outside the package is a variant of its own, named first by its
    import path (``my_models.ClipMixFS: MixFS, two-step``), and so is another planner than
    Dyna-MG, named first (``dyna_random: Simple``)."""
    if identity.get("planner") not in (None, "dyna_mg"):
        return f"{identity['planner']}: " + variant_name({**identity, "planner": "dyna_mg"},
                                                         config)
    own = [identity[f"{p}_class"] for p in PARTS if not of_package(identity.get(f"{p}_class"))]
    if own:
        return f"{', '.join(own)}: " + variant_name(
            {**identity, **{f"{p}_class": None for p in PARTS}}, config)
    if identity.get("model") != "mixfs":
        return model_label(identity.get("model"), identity.get("update_rule"))
    if identity.get("update_rule") != "autograd":
        return "MixFS, two-step"
    return f"MixFS, autograd, {model_error.autograd(config)}"


def runs_frame(sweep: data.Sweep, left_out: list[sweeps.LeftOut],
               structure: bool = False) -> pd.DataFrame:
    """A row per run of every complete control job with a model and its errors: ``variant``
    (and its classes' source, ``code``), ``model``, ``update_rule``, ``reward_sources``, ``job``,
    ``run``, ``auc``, the four errors and, with ``structure``, the predecessor links of its
    final matrix (``model_error``). The other complete jobs go into ``left_out``, a job without
    the links (a planner without th2, a task without true columns) among them."""
    import pandas as pd

    rows = []
    for job in sweep.complete():
        errors = job.metrics.get("model_errors") or {}
        # Simple has no state part, so no state error: NaN, left out of that error's numbers
        missing = [e for e in ERRORS if e != "state_error" and errors.get(e) is None]
        if missing or job.kind != data.NAVIGATION:
            why = ("an accuracy job: no planning" if job.kind != data.NAVIGATION
                   else f"no {', '.join(missing)} in its model_errors" if errors
                   else f"its agent ({sweep.label(job.identity)}) has no model, so no model errors")
            left_out.append(sweeps.LeftOut(job.path, why, job.status))
            continue
        extra = {}
        if structure:
            found = model_error.inspect(job.path)
            edges = found["predecessors"]
            if edges is None or edges["recall"] is None:
                why = (f"its planner ({job.identity.get('planner')}) has no th2" if edges is None
                       else f"its task has no true columns ({found['cannot']})")
                left_out.append(sweeps.LeftOut(
                    job.path, "--structure counts Dyna-MG's predecessor links (max_a F_a[i, j] "
                    f"> th2) against the true columns'; {why}", job.status))
                continue
            extra = {key: edges[part][found["runs_kept"]].tolist() for key, part in
                     zip(STRUCTURE, ("links", "recall", "precision"), strict=True)}
        name, identity = variant_name(job.identity, job.config), job.identity
        code = ", ".join(f"agent.{k}={short(v)}" for k, v in identity.items()
                         if k.endswith("_source") and v)
        for n, (run, returns) in enumerate(zip(job.metrics["runs_kept"], job.metrics["returns"],
                                               strict=True)):
            rows.append({"variant": name, "code": code, "model": identity.get("model"),
                         "update_rule": identity.get("update_rule"),
                         "reward_sources": bool(identity.get("reward_sources")),
                         "job": job.id, "run": run, "auc": float(np.mean(returns)),
                         **{e: np.nan if errors.get(e) is None else float(errors[e][n])
                            for e in ERRORS}, **{k: v[n] for k, v in extra.items()}})
    if not rows:
        why = "; ".join(map(str, left_out))  # each job, and why it makes no row
        raise data.SweepError("no complete job of an agent with a model and its matrix errors"
                              + (f": {why}" if why else ""))
    frame = pd.DataFrame(rows)  # two sources of one class are two variants, never pooled:
    apart = frame.groupby("variant")["code"].transform("nunique") > 1
    frame.loc[apart, "variant"] += ", " + frame.loc[apart, "code"]
    return frame


def correlations(frame: pd.DataFrame, error: str, seed: int = 0) -> dict[str, tuple]:
    """``{"variants", "runs", "within"}``: each ``(rho, lo, hi, n)`` of ``error`` with the AUC
    over ``frame`` (one set of variants, one setting of reward sources): of the variants' means,
    of every run pooled, and the mean of each variant's own rho (a variant whose runs all tie
    left out), whose bootstrap resamples the runs inside each variant."""
    rng = np.random.default_rng(seed)

    def resampled(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        i = rng.integers(0, len(x), (RESAMPLES, len(x)))
        return spearman(x[i], y[i])

    frame, out = frame[np.isfinite(frame[error])], {}
    groups = [(g[error].to_numpy(), g["auc"].to_numpy()) for _, g in frame.groupby("variant")]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for name, table in (("variants", frame.groupby("variant")[[error, "auc"]].mean()),
                            ("runs", frame)):
            x, y = table[error].to_numpy(), table["auc"].to_numpy()
            out[name] = (float(spearman(x, y)), *np.nanpercentile(resampled(x, y), (2.5, 97.5)),
                         len(x))
        within = np.nanmean(np.stack([resampled(x, y) for x, y in groups], axis=1), axis=1)
        out["within"] = (float(np.nanmean([spearman(x, y) for x, y in groups])),
                         *np.nanpercentile(within, (2.5, 97.5)), len(groups))
    return out


def sets(frame: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """The two sets of variants: MixFS's update rules, and Simple against two-step MixFS."""
    two_step = (frame.model == "mixfs") & (frame.update_rule == "two_step")
    return {RULES_SET: frame[frame.model == "mixfs"],
            MODELS_SET: frame[(frame.model == "simple") | two_step]}


def _rho(value: tuple) -> str:
    rho, lo, hi, _ = value
    return "" if not np.isfinite(rho) else f"{rho:+.2f} [{lo:+.2f}, {hi:+.2f}]"


def tables(frame: pd.DataFrame) -> str:
    """The variants' means, and the rank correlations of each error with the AUC."""
    shown = [*ERRORS, *(k for k in STRUCTURE if k in frame)]
    means = (frame.groupby(["reward_sources", "variant"])[["auc", *shown]].mean()
             .reset_index().sort_values(["reward_sources", "auc"], ascending=[True, False]))
    rows = [["yes" if r.reward_sources else "no", r.variant, f"{r.auc:.4f}",
             *("" if np.isnan(getattr(r, e)) else f"{getattr(r, e):.4f}" for e in shown)]
            for r in means.itertuples()]
    out = [style.markdown_table(["reward sources", "variant", "AUC", *shown], rows,
                                right=set(range(2, 3 + len(shown))))]
    rows = []
    for name, part in sets(frame).items():
        for sources, sub in part.groupby("reward_sources"):
            for error in shown if sub.variant.nunique() > 1 else ():
                if not sub[error].isna().any():  # Simple's state error
                    c = correlations(sub, error)
                    rows.append([name, "yes" if sources else "no", error,
                                 f"{_rho(c['variants'])} (n = {c['variants'][3]})",
                                 f"{_rho(c['runs'])} (n = {c['runs'][3]})", _rho(c["within"])])
    out.append(style.markdown_table(["variants", "reward sources", "error", "rho over variants",
                                     "rho over runs", "rho within variants"], rows))
    return "\n\n".join(out)


def plot(frame: pd.DataFrame, out: Path) -> None:
    """A scatter of the AUC against each error (and the predecessor links) without and with
    reward sources: each run a small point, each variant's mean a large one; the title gives
    Spearman's rho over MixFS's update rules."""
    style.use_agg()
    import matplotlib.pyplot as plt

    names = sorted(frame.variant.unique(), key=lambda v: (not v.startswith("Simple"),
                                                          "two-step" not in v, v))
    colours = {v: plt.get_cmap("tab10")(n % 10) for n, v in enumerate(names)}
    settings = sorted(frame.reward_sources.unique())
    shown = [*ERRORS, *(["predecessor_links"] if "predecessor_links" in frame else [])]
    fig, axes = plt.subplots(len(settings), len(shown), squeeze=False, layout="constrained",
                             figsize=(4.0 * len(shown), 3.4 * len(settings) + 1.0))
    try:
        for row, sources in zip(axes, settings, strict=True):
            sub = frame[frame.reward_sources == sources]
            rules = sets(sub)[RULES_SET]
            for ax, error in zip(row, shown, strict=True):
                for v, part in ((v, sub[sub.variant == v]) for v in names):
                    if part.empty:
                        continue
                    look = {"color": colours[v], "marker": "s" if v.startswith("Simple") else "o"}
                    ax.scatter(part[error], part.auc, s=8, alpha=0.35, linewidths=0, **look)
                    ax.scatter(part[error].mean(), part.auc.mean(), s=70, edgecolors="black",
                               linewidths=0.8, label=v, zorder=3, **look)
                if rules.variant.nunique() > 1:
                    c = correlations(rules, error)
                    ax.set_title(f"rho: variants {c['variants'][0]:+.2f}, runs "
                                 f"{c['runs'][0]:+.2f}", fontsize=9)
                if error == "state_error":  # from 0.02 (two-step) to 2 (plain autograd)
                    ax.set_xscale("log")
                ax.set(xlabel=ERROR_NAMES[error],
                       ylabel=f"AUC ({'with' if sources else 'no'} reward sources)")
                ax.grid(alpha=0.3)
        fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="outside lower center",
                   ncols=4, fontsize=8)
        fig.suptitle("Which model error predicts planning (Dyna-MG in the maze, 25 runs a "
                     "variant; large: the variant's mean; rho: Spearman over MixFS's update "
                     "rules)", fontsize=10)
        fig.savefig(out, dpi=style.DPI)
    finally:
        plt.close(fig)


def add_arguments(parser) -> None:
    cli.add_dirs(parser, "control jobs")
    parser.add_argument("--out", type=Path, metavar="OUT.png", help="also draw the scatters")
    parser.add_argument("--structure", action="store_true",
                        help="also the predecessor links of each job's final matrix (max_a "
                             "F_a[i, j] > th2: how many, and their recall and precision against "
                             "the true columns'), read from its model_state.pt")


def run(args) -> None:
    left_out: list[sweeps.LeftOut] = []
    sweep = sweeps.load(args.dirs, left_out=left_out)
    frame = runs_frame(sweep, left_out, structure=args.structure)
    print(tables(frame))
    sweeps.print_left_out(left_out, jobs=len(sweep.jobs))
    if args.out is not None:
        plot(frame, args.out)
        print(f"\nwrote {args.out}")


main = cli.alias("planning-errors")

if __name__ == "__main__":
    sys.exit(main())
