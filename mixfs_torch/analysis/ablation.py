"""The update-rule ablation: MixFS learned by Alg. 2's two-step rule against full autograd.

    python -m mixfs_torch.accuracy -m experiment=ablation_update_rule \\
        hydra.sweep.dir=outputs/multirun/abl_acc
    python -m mixfs_torch.navigate -m experiment=ablation_update_rule reward_sources=false,true \\
        hydra.sweep.dir=outputs/multirun/abl_nav
    python -m mixfs_torch.analysis.ablation outputs/multirun/abl_acc outputs/multirun/abl_nav \\
        --out outputs/ablation.png

One figure of three panels: (a) Fig. 2, the RMS of the predicted next feature vector against
N_smp1; (b) Fig. 4, Dyna-MG's learning curves without reward sources; (c) Fig. 5, the same with
reward sources; each the mean over runs with its 95% percentile-bootstrap band. A Markdown table
on stdout gives, per rule, the RMS at N_smp1 = 10, 100, 500, 2000 and the area under the curve and
the mean return over the last episodes with and without reward sources, each with its interval,
and the paired difference autograd - two-step.

Pairing: run ``r`` of a job draws everything from the streams of ``(seed, first_run + r)``
(``mixfs_torch.seeding``), whatever the update rule. Two runs of the two rules with the same seed
and run index therefore share the basis (the 2-D task's noisy NGnet) and the random streams (the
1-D task's training samples, the 2-D task's action noise), so their difference removes what the
runs share, and its bootstrap over pairs is a sharper test than two overlapping intervals
(``sweeps.pair_runs``).

The agents compared are the package's MixFS: any other agent of the two sweeps (a MixFS of
one's own class among them), and every job that is not complete, is named under the table.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

from mixfs_torch.analysis import fig2, navigation, style, sweeps
from mixfs_torch.identity import PARTS, label, of_package

log = logging.getLogger(__name__)

TWO_STEP, AUTOGRAD = "two_step", "autograd"
RULES = (TWO_STEP, AUTOGRAD)
RULE_NAME = {TWO_STEP: "two-step (Alg. 2)", AUTOGRAD: "autograd"}
RULE_LEGEND = {TWO_STEP: "two-step rule (Alg. 2)",
               AUTOGRAD: r"autograd (one SGD step through $\phi$)"}
TASK_NAME = {"fig2": "Fig. 2 (1-D)", "fig4": "Fig. 4 (maze)",
             "fig5": "Fig. 5 (maze, reward sources)"}


# --- loading -----------------------------------------------------------------------------------

def by_rule(agents: list[sweeps.Setting], where: str,
            left_out: list[sweeps.LeftOut]) -> dict[str, sweeps.Setting]:
    """The two MixFS agents of a sweep, by the update rule their metrics name: the package's
    MixFS (a class of one's own, whatever ``model`` it says, is another model); any other agent
    goes into ``left_out``."""
    found: dict[str, sweeps.Setting] = {}
    for agent in agents:
        rule = agent.identity.get("update_rule")
        if agent.identity.get("model") != "mixfs" or rule not in RULES or not all(
                of_package(agent.identity.get(f"{part}_class")) for part in PARTS):
            left_out.append(sweeps.LeftOut(
                where, f"{agent.label} is not the package's MixFS agent with one of the rules "
                       f"{', '.join(RULES)}; left out ({', '.join(j.id for j in agent.jobs)})"))
            continue
        if rule in found:
            raise sweeps.SweepError(f"{where}: two agents learn by the {rule} rule, "
                                    f"{found[rule].label!r} and {agent.label!r}; give the ablation "
                                    "one sweep of experiment=ablation_update_rule")
        found[rule] = agent
    missing = [r for r in RULES if r not in found]
    if missing:
        raise sweeps.SweepError(f"{where}: no MixFS agent with the {' or '.join(missing)} rule "
                                f"(found: {', '.join(a.label for a in agents)}); the sweep "
                                "experiment=ablation_update_rule runs both")
    return found


def load(root: Path, kind: str, argname: str, left_out: list[sweeps.LeftOut]) -> sweeps.Sweep:
    """The jobs of one sweep directory, with an error that names the argument; the jobs no row
    holds go into ``left_out``."""
    try:
        return sweeps.load([root], kind, left_out=left_out)
    except sweeps.SweepError as e:
        other = sweeps.NAVIGATION if kind == sweeps.ACCURACY else sweeps.ACCURACY
        try:
            sweeps.load([root], other, left_out=[])
        except sweeps.SweepError:
            raise sweeps.SweepError(f"{argname} {root}: {e}") from None
        raise sweeps.SweepError(f"{argname} {root} holds {other} jobs, not {kind} jobs; the "
                                "accuracy sweep comes first, the navigation sweep second") from None


def accuracy_panel(root: Path, left_out: list[sweeps.LeftOut]) -> dict[str, dict]:
    """Per rule, ``fig2.accuracy_curves``'s curve; the jobs and agents it leaves out go into
    ``left_out``."""
    sweep = load(root, sweeps.ACCURACY, "ACCURACY_SWEEP_DIR", left_out)
    agents = by_rule(sweeps.group_agents(sweep), f"ACCURACY_SWEEP_DIR {root}", left_out)
    curves = {rule: fig2.accuracy_curves([agent])[0] for rule, agent in agents.items()}
    if not np.array_equal(curves[TWO_STEP]["n"], curves[AUTOGRAD]["n"]):
        raise sweeps.SweepError(f"ACCURACY_SWEEP_DIR {root}: the two rules were evaluated at "
                                "different n_samples")
    return curves


def navigation_panels(root: Path, last: int | None, left_out: list[sweeps.LeftOut]
                      ) -> tuple[dict[str, dict[str, dict]], int]:
    """``{"fig4": {rule: curve}, "fig5": {rule: curve}}``, the curves of
    ``navigation.learning_curves``, and the window of their "last episodes" summaries; the
    jobs and agents they leave out go into ``left_out``."""
    sweep = load(root, sweeps.NAVIGATION, "NAVIGATION_SWEEP_DIR", left_out)
    last = sweeps.last_episodes(sweep.complete(), last)
    panels = {}
    for task, sources in (("fig4", False), ("fig5", True)):
        part = [j for j in sweep.complete() if bool(j.identity["reward_sources"]) == sources]
        where = f"NAVIGATION_SWEEP_DIR {root} (reward_sources={str(sources).lower()})"
        if not part:
            raise sweeps.SweepError(f"{where}: no jobs; run the navigation sweep with "
                                    "reward_sources=false,true to get Figs. 4 and 5")
        agents = by_rule(sweeps.group_agents(sweep, part), where, left_out)
        panels[task] = {rule: navigation.learning_curves([agent], last)[0]
                        for rule, agent in agents.items()}
    return panels, last


# --- summaries ---------------------------------------------------------------------------------

def summary_row(task: str, quantity: str, two_step: np.ndarray, autograd: np.ndarray,
                pairs: tuple[np.ndarray, np.ndarray] | None, lower_is_better: bool) -> dict:
    """The table's numbers for one quantity given per run (``[R]`` per rule); ``pairs`` is
    ``sweeps.pair_runs``'s answer (two-step first)."""
    row = {"task": task, "quantity": quantity, "runs": (len(two_step), len(autograd)),
           TWO_STEP: style.mean_ci(two_step), AUTOGRAD: style.mean_ci(autograd),
           "diff": None, "pairs": 0, "better": None, "ties": 0}
    if pairs is not None:
        diff = autograd[pairs[1]] - two_step[pairs[0]]  # [P]
        row.update(diff=style.mean_ci(diff), pairs=len(diff),
                   better=int(np.sum(diff < 0 if lower_is_better else diff > 0)),
                   ties=int(np.sum(diff == 0)))
    return row


def summaries(accuracy: dict[str, dict], navigation_curves: dict[str, dict[str, dict]],
              last: int, at: tuple[int, ...] = fig2.TABLE_N) -> list[dict]:
    rows = []
    a, b = accuracy[TWO_STEP], accuracy[AUTOGRAD]
    pairs = sweeps.pair_runs(a["agent"], b["agent"], "rms_runs", TASK_NAME["fig2"])
    for n in at:
        i = int(np.argmin(np.abs(a["n"] - n)))
        quantity = f"RMS at N_smp1 = {n}"
        if a["n"][i] != n:  # not evaluated there: say which N the row is from
            quantity += f" (N={a['n'][i]:g})"
        rows.append(summary_row(TASK_NAME["fig2"], quantity, a["rms"][:, i], b["rms"][:, i],
                                pairs, lower_is_better=True))
    for task in ("fig4", "fig5"):
        a, b = navigation_curves[task][TWO_STEP], navigation_curves[task][AUTOGRAD]
        e = a["returns"].shape[1]
        if b["returns"].shape[1] != e:
            raise sweeps.SweepError(f"{TASK_NAME[task]}: the two rules ran {e} and "
                                    f"{b['returns'].shape[1]} episodes")
        k = min(last, e)
        pairs = sweeps.pair_runs(a["agent"], b["agent"], "returns", TASK_NAME[task])
        for quantity, per_run in (("AUC (mean return, all episodes)", lambda r: r.mean(axis=1)),
                                  (f"mean return, last {k} episodes",
                                   lambda r, k=k: r[:, -k:].mean(axis=1))):
            rows.append(summary_row(TASK_NAME[task], quantity, per_run(a["returns"]),
                                    per_run(b["returns"]), pairs, lower_is_better=False))
    return rows


def table(rows: list[dict]) -> str:
    header = ["task", "quantity", "runs", RULE_NAME[TWO_STEP], RULE_NAME[AUTOGRAD], "pairs",
              "autograd - two-step (paired)", "autograd better in"]
    body = []
    for r in rows:
        fmt = style.value_format([*r[TWO_STEP], *r[AUTOGRAD]])
        cells = [r["task"], r["quantity"], f"{r['runs'][0]} / {r['runs'][1]}",
                 style.mean_interval(*r[TWO_STEP], fmt), style.mean_interval(*r[AUTOGRAD], fmt)]
        if r["diff"] is None:
            cells += ["0", "n/a", "n/a"]
        else:
            better = f"{r['better']}/{r['pairs']}" + (f" ({r['ties']} ties)" if r["ties"] else "")
            cells += [str(r["pairs"]),
                      style.mean_interval(*r["diff"], style.value_format(r["diff"])), better]
        body.append(cells)
    return style.markdown_table(header, body, right={2, 5, 7})


NOTE = """\
Mean over runs [95% percentile-bootstrap interval]. Paired: the per-run difference autograd -
two-step between runs with the same seed and run index, which share the basis and the random
streams (1-D: the training samples; maze: the noisy NGnet and the action-noise stream, though the
paths part once the agents do); its interval bootstraps over pairs, so an interval that excludes
0 is a difference the runs' spread does not explain. "runs": two-step / autograd. "autograd
better in": pairs in which autograd has the lower RMS or the higher return."""


# --- the figure --------------------------------------------------------------------------------

def plot(accuracy: dict[str, dict], navigation_curves: dict[str, dict[str, dict]], out: Path,
         title: str, smooth: int) -> None:
    style.use_agg()
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(16, 5.6), layout="constrained",
                             gridspec_kw={"width_ratios": [1, 1.1, 1.1]})
    legend = {"loc": "upper center", "bbox_to_anchor": (0.5, -0.13), "fontsize": 8.5,
              "title_fontsize": 8.5}  # below the panels: the curves fill them

    ax = axes[0]
    fig2.draw_accuracy(ax, [accuracy[rule] for rule in RULES], names=[
        f"MixFS, {RULE_LEGEND[rule]}\n{len(accuracy[rule]['rms'])} runs" for rule in RULES])
    ax.set_ylabel("RMS of predicted next feature vector (lower is better)")
    ax.set_title("(a) Fig. 2: accuracy on the 1-D system")
    ax.legend(title=style.BAND_TITLE, **legend)

    panel_title = {"fig4": "(b) Fig. 4: Dyna-MG, no reward sources",
                   "fig5": "(c) Fig. 5: Dyna-MG with reward sources"}
    for ax, task in zip(axes[1:], ("fig4", "fig5"), strict=True):
        curves = [navigation_curves[task][rule] for rule in RULES]
        names = []
        for rule, c in zip(RULES, curves, strict=True):
            # the planner and model without the rule, which the legend words itself
            planner = label({**c["agent"].identity, "update_rule": None})
            auc = style.mean_interval(*c["auc"], "{:.3f}")
            names.append(f"{planner}, {RULE_LEGEND[rule]}\n{len(c['returns'])} runs, AUC {auc}")
        navigation.draw_returns(ax, curves, smooth, names=names, lw=1.4)
        ax.set_title(panel_title[task])
        legend_title = style.BAND_TITLE
        if smooth > 1:
            legend_title += f"\n(each run's moving average over {smooth} episodes)"
        ax.legend(title=legend_title, **legend)
    axes[1].set_ylabel("return per episode")
    axes[2].sharey(axes[1])
    fig.suptitle(title)
    fig.savefig(out, dpi=style.DPI)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m mixfs_torch.analysis.ablation",
        description="The MixFS update-rule ablation (two-step rule of Alg. 2 against full "
                    "autograd): one figure of Fig. 2's RMS against N_smp1 and Figs. 4 and 5's "
                    "learning curves, with 95% bootstrap bands, and a Markdown table of the RMS "
                    "at N_smp1 = " + ", ".join(map(str, fig2.TABLE_N)) + ", the AUC and "
                    "the mean return over the last episodes (the jobs' config.last_episodes, or "
                    "--last) per rule, with the paired difference autograd - two-step (runs "
                    "with the same seed and run index share basis and random streams).")
    parser.add_argument("accuracy", type=Path, metavar="ACCURACY_SWEEP_DIR",
                        help="multirun directory of python -m mixfs_torch.accuracy -m "
                             "experiment=ablation_update_rule")
    parser.add_argument("navigation", type=Path, metavar="NAVIGATION_SWEEP_DIR",
                        help="multirun directory of python -m mixfs_torch.navigate -m "
                             "experiment=ablation_update_rule reward_sources=false,true")
    parser.add_argument("--out", type=Path, default=Path("docs/ablation.png"),
                        help="PNG to write (default: %(default)s)")
    parser.add_argument("--title", default="MixFS update rule: two-step (Alg. 2) vs autograd",
                        help="figure title (default: %(default)s)")
    navigation.add_episode_options(parser)
    parser.add_argument("--table-only", action="store_true", help="print the table, no figure")
    args = navigation.check_episode_options(parser, parser.parse_args(argv))
    sweeps.setup_logging()
    left_out: list[sweeps.LeftOut] = []
    try:
        accuracy = accuracy_panel(args.accuracy, left_out)
        navigation_curves, last = navigation_panels(args.navigation, args.last, left_out)
        rows = summaries(accuracy, navigation_curves, last)
    except sweeps.SweepError as e:
        sweeps.refuse(parser, e)
    print(table(rows))
    print()
    print(NOTE)
    sweeps.print_left_out(left_out)
    if not args.table_only:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        plot(accuracy, navigation_curves, args.out, args.title, args.smooth)
        log.info("wrote %s", args.out)


if __name__ == "__main__":
    main()
