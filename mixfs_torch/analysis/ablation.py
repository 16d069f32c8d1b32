"""``ablation``: MixFS learned by Alg. 2's two-step rule against full autograd, run by run."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from mixfs_torch.analysis import cli, data, fig2, navigation, paired, style, summaries, sweeps
from mixfs_torch.identity import label

log = logging.getLogger(__name__)

DESCRIPTION = (
    "The MixFS update-rule ablation: the two-step rule against full autograd, run by run. A "
    "figure of Fig. 2's RMS against N_smp1 and Figs. 4 and 5's learning curves with 95% "
    "bootstrap bands, and a table of the RMS at N_smp1 = " + ", ".join(map(str, fig2.TABLE_N))
    + ", the AUC and the mean return over the last episodes per rule (Alg. 2's two-step, "
    "autograd), with the paired difference autograd - two-step: run r of a job draws from the "
    "streams of (seed, first_run + r) whatever its rule. Only the package's MixFS is compared: "
    "every other agent, and every job that is not complete, is named under the table.")
TWO_STEP, AUTOGRAD = RULES = ("two_step", "autograd")
RULE_NAME = {TWO_STEP: "two-step (Alg. 2)", AUTOGRAD: "autograd"}
RULE_LEGEND = {TWO_STEP: "two-step rule (Alg. 2)",
               AUTOGRAD: r"autograd (one SGD step through $\phi$)"}
TASKS = {"fig2": "Fig. 2 (1-D)", "fig4": "Fig. 4 (maze)", "fig5": "Fig. 5 (maze, reward sources)"}
PANELS = {"fig4": "(b) Fig. 4: Dyna-MG, no reward sources",
          "fig5": "(c) Fig. 5: Dyna-MG with reward sources"}
TITLE = "MixFS update rule: two-step (Alg. 2) vs autograd"


def by_rule(sweep: data.Sweep, jobs: list[data.Job] | None, where: str,
            left_out: list[sweeps.LeftOut]) -> dict[str, sweeps.Setting]:
    """The package's MixFS agents of the jobs by update rule; any other agent (a class of one's
    own, whatever ``model`` it says, among them) goes into ``left_out``."""
    found: dict[str, sweeps.Setting] = {}
    agents = sweeps.group_agents(sweep, jobs)
    for agent in agents:
        rule = agent.identity.get("update_rule")
        if (agent.identity.get("model") != "mixfs" or rule not in RULES
                or not paired.package_agent(agent.identity)):
            left_out.append(sweeps.LeftOut(
                where, f"{agent.label} is not the package's MixFS agent with one of the rules "
                       f"{', '.join(RULES)}; left out ({', '.join(j.id for j in agent.jobs)})"))
        elif rule in found:
            raise data.SweepError(f"{where}: two agents learn by the {rule} rule, "
                                  f"{found[rule].label!r} and {agent.label!r}; give the "
                                  "ablation one sweep of experiment=ablation_update_rule")
        else:
            found[rule] = agent
    missing = [r for r in RULES if r not in found]
    if missing:
        raise data.SweepError(f"{where}: no MixFS agent with the {' or '.join(missing)} rule "
                              f"(found: {', '.join(a.label for a in agents)}); the sweep "
                              "experiment=ablation_update_rule runs both")
    return found


def load(root: Path, kind: str, argname: str, left_out: list[sweeps.LeftOut]) -> data.Sweep:
    """The jobs of one sweep directory, which must be of ``kind``; errors name the argument."""
    try:
        sweep = sweeps.load([root], left_out=left_out)
        found = sweep.kind
    except data.SweepError as e:
        raise data.SweepError(f"{argname} {root}: {e}") from None
    if found != kind:
        raise data.SweepError(f"{argname} {root} holds {found} jobs, not {kind} jobs; the "
                              "accuracy sweep comes first, the navigation sweep second")
    return sweep


def settings(args, left_out: list[sweeps.LeftOut]) -> tuple[dict[str, dict], int]:
    """Per task (``TASKS``), the two rules' settings, and the window of the "last episodes"
    numbers; the jobs and agents no row holds go into ``left_out``."""
    sweep = load(args.accuracy, data.ACCURACY, "ACCURACY_SWEEP_DIR", left_out)
    found = {"fig2": by_rule(sweep, None, f"ACCURACY_SWEEP_DIR {args.accuracy}", left_out)}
    sweep = load(args.navigation, data.NAVIGATION, "NAVIGATION_SWEEP_DIR", left_out)
    for task, sources in (("fig4", False), ("fig5", True)):
        part = [j for j in sweep.complete() if bool(j.identity["reward_sources"]) == sources]
        where = f"NAVIGATION_SWEEP_DIR {args.navigation} (reward_sources={str(sources).lower()})"
        if not part:
            raise data.SweepError(f"{where}: no jobs; run the navigation sweep with "
                                  "reward_sources=false,true to get Figs. 4 and 5")
        found[task] = by_rule(sweep, part, where, left_out)
    return found, sweeps.last_episodes(sweep.complete(), args.last)


def table(found: dict[str, dict], last: int) -> str:
    """Per task and quantity (``paired.differences``), each rule's mean over all its runs and the
    paired difference autograd - two-step, where runs pair."""
    body = []
    for task, agents in found.items():
        for r in paired.differences(agents[TWO_STEP], agents[AUTOGRAD], last, fig2.TABLE_N
                                    if task == "fig2" else (), TASKS[task], False)[0]:
            fmt = summaries.number_format([*r["first"], *r["second"]])
            d = r["diff"]
            body.append([TASKS[task], r["quantity"], f"{r['runs'][0]} / {r['runs'][1]}",
                         paired.interval(r["first"], fmt), paired.interval(r["second"], fmt),
                         *(["0", "n/a", "n/a"] if d is None else
                           [str(d["pairs"]), paired.interval(d), paired.better(d)])])
    return style.markdown_table(
        ["task", "quantity", "runs", RULE_NAME[TWO_STEP], RULE_NAME[AUTOGRAD], "pairs",
         "autograd - two-step (paired)", "autograd better in"], body, right={2, 5, 7})


NOTE = """\
Mean over runs [95% percentile-bootstrap interval]. Paired: the per-run difference autograd -
two-step between runs with the same seed and run index, which share the basis and the random
streams (1-D: the training samples; maze: the noisy NGnet and the action-noise stream, though the
paths part once the agents do); its interval bootstraps over pairs, so an interval that excludes
0 is a difference the runs' spread does not explain. "runs": two-step / autograd. "autograd
better in": pairs in which autograd has the lower RMS or the higher return."""


def plot(found: dict[str, dict], last: int, out: Path, title: str, smooth: int) -> None:
    """Three panels: Fig. 2's RMS, Figs. 4 and 5's learning curves, per rule."""
    style.use_agg()
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(16, 5.6), layout="constrained",
                             gridspec_kw={"width_ratios": [1, 1.1, 1.1]})
    legend = {"loc": "upper center", "bbox_to_anchor": (0.5, -0.13), "fontsize": 8.5,
              "title_fontsize": 8.5}  # below the panels: the curves fill them
    curves = fig2.accuracy_curves([found["fig2"][rule] for rule in RULES])
    fig2.draw_accuracy(axes[0], curves, names=[f"MixFS, {RULE_LEGEND[r]}\n{len(c['rms'])} runs"
                                                for r, c in zip(RULES, curves, strict=True)])
    axes[0].set_ylabel("RMS of predicted next feature vector (lower is better)")
    axes[0].set_title("(a) Fig. 2: accuracy on the 1-D system")
    axes[0].legend(title=style.BAND_TITLE, **legend)
    for ax, (task, panel) in zip(axes[1:], PANELS.items(), strict=True):
        curves = navigation.learning_curves([found[task][rule] for rule in RULES], last)
        names = []
        for rule, c in zip(RULES, curves, strict=True):
            # the planner and model without the rule, which the legend words itself
            planner = label({**c["agent"].identity, "update_rule": None})
            auc = summaries.interval(*summaries.mean_ci(summaries.auc(c["returns"])), "{:.3f}")
            names.append(f"{planner}, {RULE_LEGEND[rule]}\n{len(c['returns'])} runs, AUC {auc}")
        navigation.draw_returns(ax, curves, smooth, names=names, lw=1.4)
        ax.set_title(panel)
        ax.legend(title=style.BAND_TITLE + (
            f"\n(each run's moving average over {smooth} episodes)" if smooth > 1 else ""),
            **legend)
    axes[1].set_ylabel("return per episode")
    axes[2].sharey(axes[1])
    fig.suptitle(title)
    fig.savefig(out, dpi=style.DPI)
    plt.close(fig)


def add_arguments(parser) -> None:
    parser.add_argument("accuracy", type=Path, metavar="ACCURACY_SWEEP_DIR",
                        help="multirun directory of python -m mixfs_torch.accuracy -m "
                             "experiment=ablation_update_rule")
    parser.add_argument("navigation", type=Path, metavar="NAVIGATION_SWEEP_DIR",
                        help="multirun directory of python -m mixfs_torch.navigate -m "
                             "experiment=ablation_update_rule reward_sources=false,true")
    cli.add_figure(parser, "docs/ablation.png", title=f"figure title (default: {TITLE})")
    cli.add_episodes(parser)
    parser.add_argument("--table-only", action="store_true", help="print the table, no figure")


def run(args) -> None:
    left_out: list[sweeps.LeftOut] = []
    found, last = settings(args, left_out)
    print(table(found, last))
    print()
    print(NOTE)
    sweeps.print_left_out(left_out)
    if not args.table_only:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        plot(found, last, args.out, args.title or TITLE, args.smooth)
        log.info("wrote %s", args.out)


main = cli.alias("ablation")

if __name__ == "__main__":
    sys.exit(main())
