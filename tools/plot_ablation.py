"""The update-rule ablation: MixFS learned by Alg. 2's two-step rule against full autograd.

    python -m mixfs_torch.accuracy -m experiment=ablation_update_rule hydra.sweep.dir=abl/accuracy
    python -m mixfs_torch.navigate -m experiment=ablation_update_rule reward_sources=false,true \\
        hydra.sweep.dir=abl/navigate
    python tools/plot_ablation.py abl/accuracy abl/navigate --out docs/ablation.png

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
runs share, and its bootstrap over pairs is a sharper test than two overlapping intervals.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path[:0] = [str(Path(__file__).resolve().parent), str(Path(__file__).resolve().parents[1])]
import plot_fig2  # noqa: E402
import plot_navigation  # noqa: E402
import runs  # noqa: E402

TWO_STEP, AUTOGRAD = "two_step", "autograd"
RULES = (TWO_STEP, AUTOGRAD)
RULE_NAME = {TWO_STEP: "two-step (Alg. 2)", AUTOGRAD: "autograd"}
RULE_LEGEND = {TWO_STEP: "two-step rule (Alg. 2)",
               AUTOGRAD: r"autograd (one SGD step through $\phi$)"}
TASK_NAME = {"fig2": "Fig. 2 (1-D)", "fig4": "Fig. 4 (maze)",
             "fig5": "Fig. 5 (maze, reward sources)"}


# --- loading -----------------------------------------------------------------------------------

def update_rule(agent: runs.Agent) -> str | None:
    """``two_step`` or ``autograd`` for a MixFS agent (its config, else its label); else None."""
    if "MixFS" not in agent.label:
        return None
    model = agent.jobs[0].config.get("model")
    rule = model.get("update_rule") if isinstance(model, dict) else None
    if rule is None:
        rule = AUTOGRAD if "autograd" in agent.label else TWO_STEP
    return str(rule)


def run_ids(agent: runs.Agent, key: str) -> list[tuple] | None:
    """``(seed, run index)`` of every row of ``agent.stack(key)``, or None where a job's config
    does not say. Row ``k`` of a job is run ``first_run + k`` (``mixfs_torch.seeding``), or
    ``first_run + runs_kept[k]`` where the job dropped runs (``on_nonfinite=drop``)."""
    ids = []
    for job in agent.jobs:
        c = job.config
        if not all(isinstance(c.get(k), int) for k in ("seed", "first_run")):
            return None
        rows = len(job.metrics[key])
        kept = job.metrics.get("runs_kept")
        if kept is None:
            kept = range(rows)
        elif len(kept) != rows:
            raise runs.RunsError(f"{job.path / 'metrics.json'}: runs_kept names {len(kept)} "
                                 f"runs but '{key}' has {rows}")
        ids += [(c["seed"], c["first_run"] + int(k)) for k in kept]
    return ids


def by_rule(agents: list[runs.Agent], where: str) -> dict[str, runs.Agent]:
    """The two MixFS agents of a sweep, by update rule; any other agent is left out."""
    found: dict[str, runs.Agent] = {}
    for agent in agents:
        rule = update_rule(agent)
        if rule not in RULES:
            runs.log.warning("%s: %s is not a MixFS agent with one of the rules %s; left out",
                             where, agent.label, ", ".join(RULES))
            continue
        if rule in found:
            raise runs.RunsError(f"{where}: two agents learn by the {rule} rule, "
                                 f"{found[rule].label!r} and {agent.label!r}; give the ablation "
                                 "one sweep of experiment=ablation_update_rule")
        found[rule] = agent
    missing = [r for r in RULES if r not in found]
    if missing:
        raise runs.RunsError(f"{where}: no MixFS agent with the {' or '.join(missing)} rule "
                             f"(found: {', '.join(a.label for a in agents)}); the sweep "
                             "experiment=ablation_update_rule runs both")
    return found


def load(root: Path, kind: str, argname: str) -> list[runs.Job]:
    """The jobs of one sweep directory, with an error that names the argument."""
    try:
        return runs.load_jobs([root], kind)
    except runs.RunsError as e:
        other = runs.NAVIGATION if kind == runs.ACCURACY else runs.ACCURACY
        try:
            runs.load_jobs([root], other)
        except runs.RunsError:
            raise runs.RunsError(f"{argname} {root}: {e}") from None
        raise runs.RunsError(f"{argname} {root} holds {other} jobs, not {kind} jobs; the "
                             "accuracy sweep comes first, the navigation sweep second") from None


def accuracy_panel(root: Path) -> dict[str, dict]:
    """Per rule, ``plot_fig2.accuracy_curves``'s curve with the run ids ``ids`` of its rows."""
    agents = by_rule(runs.group_agents(load(root, runs.ACCURACY, "ACCURACY_SWEEP_DIR")),
                     f"ACCURACY_SWEEP_DIR {root}")
    curves = {}
    for rule, agent in agents.items():
        (curve,) = plot_fig2.accuracy_curves([agent])
        curves[rule] = {**curve, "ids": run_ids(agent, "rms_runs")}
    n = [c["n"] for c in curves.values()]
    if not np.array_equal(n[0], n[1]):
        raise runs.RunsError(f"ACCURACY_SWEEP_DIR {root}: the two rules were evaluated at "
                             "different n_samples")
    return curves


def navigation_panels(root: Path, smooth: int) -> dict[str, dict[str, dict]]:
    """``{"fig4": {rule: curve}, "fig5": {rule: curve}}``, the curves of
    ``plot_navigation.learning_curves`` with the run ids ``ids`` of their rows."""
    jobs = load(root, runs.NAVIGATION, "NAVIGATION_SWEEP_DIR")
    panels = {}
    for task, sources in (("fig4", False), ("fig5", True)):
        part = [j for j in jobs if bool(j.config.get("reward_sources", False)) == sources]
        where = f"NAVIGATION_SWEEP_DIR {root} (reward_sources={str(sources).lower()})"
        if not part:
            raise runs.RunsError(f"{where}: no jobs; run the navigation sweep with "
                                 "reward_sources=false,true to get Figs. 4 and 5")
        agents = by_rule(runs.group_agents(part), where)
        panels[task] = {}
        for rule, agent in agents.items():
            (curve,) = plot_navigation.learning_curves([agent], smooth)
            panels[task][rule] = {**curve, "ids": run_ids(agent, "returns")}
    return panels


# --- summaries ---------------------------------------------------------------------------------

def pair_index(two_step_ids, autograd_ids, n_two_step: int, n_autograd: int,
               where: str) -> tuple[np.ndarray, np.ndarray] | None:
    """Rows ``(i, j)`` such that two-step run ``i[p]`` and autograd run ``j[p]`` have the same
    (seed, run index).

    Where the configs do not say which runs a job holds, runs are paired by position if both
    rules have as many; otherwise (or with no run in common) there is no pairing.
    """
    if two_step_ids is not None and autograd_ids is not None:
        index = {run: j for j, run in enumerate(autograd_ids)}
        pairs = [(i, index[run]) for i, run in enumerate(two_step_ids) if run in index]
        if not pairs:
            runs.log.warning("%s: the two rules share no run (seed, run index); no paired "
                             "difference", where)
            return None
        if len(pairs) < max(n_two_step, n_autograd):
            runs.log.warning("%s: only %d runs of the two rules pair up (same seed and run "
                             "index); the paired difference uses those", where, len(pairs))
        i, j = zip(*pairs, strict=True)
        return np.array(i), np.array(j)
    if n_two_step == n_autograd:
        runs.log.warning("%s: the jobs' configs do not name seed and first_run; runs are paired "
                         "by position", where)
        return np.arange(n_two_step), np.arange(n_autograd)
    runs.log.warning("%s: runs cannot be paired (no seed and first_run in the configs, %d vs %d "
                     "runs); no paired difference", where, n_two_step, n_autograd)
    return None


def _fmt(values) -> str:
    """Four decimals, or scientific notation where a number is below 1e-3."""
    nonzero = np.abs(np.asarray(values, dtype=np.float64))
    nonzero = nonzero[nonzero > 0]
    return "{:.4f}" if nonzero.size == 0 or nonzero.min() >= 1e-3 else "{:.3e}"


def summary_row(task: str, quantity: str, two_step: np.ndarray, autograd: np.ndarray,
                pairs: tuple[np.ndarray, np.ndarray] | None, lower_is_better: bool) -> dict:
    """The table's numbers for one quantity given per run (``[R]`` per rule); ``pairs`` is
    ``pair_index``'s answer."""
    row = {"task": task, "quantity": quantity, "runs": (len(two_step), len(autograd)),
           TWO_STEP: runs.mean_ci(two_step), AUTOGRAD: runs.mean_ci(autograd),
           "diff": None, "pairs": 0, "better": None, "ties": 0}
    if pairs is not None:
        diff = autograd[pairs[1]] - two_step[pairs[0]]  # [P]
        row.update(diff=runs.mean_ci(diff), pairs=len(diff),
                   better=int(np.sum(diff < 0 if lower_is_better else diff > 0)),
                   ties=int(np.sum(diff == 0)))
    return row


def summaries(accuracy: dict[str, dict], navigation: dict[str, dict[str, dict]],
              at: tuple[int, ...] = plot_fig2.TABLE_N) -> list[dict]:
    rows = []
    a, b = accuracy[TWO_STEP], accuracy[AUTOGRAD]
    pairs = pair_index(a["ids"], b["ids"], len(a["rms"]), len(b["rms"]), TASK_NAME["fig2"])
    for n in at:
        i = int(np.argmin(np.abs(a["n"] - n)))
        quantity = f"RMS at N_smp1 = {n}"
        if a["n"][i] != n:  # not evaluated there: say which N the row is from
            quantity += f" (N={a['n'][i]:g})"
        rows.append(summary_row(TASK_NAME["fig2"], quantity, a["rms"][:, i], b["rms"][:, i],
                                pairs, lower_is_better=True))
    for task in ("fig4", "fig5"):
        a, b = navigation[task][TWO_STEP], navigation[task][AUTOGRAD]
        e = a["returns"].shape[1]
        if b["returns"].shape[1] != e:
            raise runs.RunsError(f"{TASK_NAME[task]}: the two rules ran {e} and "
                                 f"{b['returns'].shape[1]} episodes")
        last = min(plot_navigation.LAST, e)
        pairs = pair_index(a["ids"], b["ids"], len(a["returns"]), len(b["returns"]),
                           TASK_NAME[task])
        for quantity, per_run in (("AUC (mean return, all episodes)", lambda r: r.mean(axis=1)),
                                  (f"mean return, last {last} episodes",
                                   lambda r, k=last: r[:, -k:].mean(axis=1))):
            rows.append(summary_row(TASK_NAME[task], quantity, per_run(a["returns"]),
                                    per_run(b["returns"]), pairs, lower_is_better=False))
    return rows


def table(rows: list[dict]) -> str:
    header = ["task", "quantity", "runs", RULE_NAME[TWO_STEP], RULE_NAME[AUTOGRAD], "pairs",
              "autograd - two-step (paired)", "autograd better in"]
    body = []
    for r in rows:
        fmt = _fmt([*r[TWO_STEP], *r[AUTOGRAD]])
        cells = [r["task"], r["quantity"], f"{r['runs'][0]} / {r['runs'][1]}",
                 runs.mean_interval(*r[TWO_STEP], fmt), runs.mean_interval(*r[AUTOGRAD], fmt)]
        if r["diff"] is None:
            cells += ["0", "n/a", "n/a"]
        else:
            better = f"{r['better']}/{r['pairs']}" + (f" ({r['ties']} ties)" if r["ties"] else "")
            cells += [str(r["pairs"]), runs.mean_interval(*r["diff"], _fmt(r["diff"])), better]
        body.append(cells)
    return runs.markdown_table(header, body, right={2, 5, 7})


NOTE = """\
Mean over runs [95% percentile-bootstrap interval]. Paired: the per-run difference autograd -
two-step between runs with the same seed and run index, which share the basis and the random
streams (1-D: the training samples; maze: the noisy NGnet and the action-noise stream, though the
paths part once the agents do); its interval bootstraps over pairs, so an interval that excludes
0 is a difference the runs' spread does not explain. "runs": two-step / autograd. "autograd
better in": pairs in which autograd has the lower RMS or the higher return."""


# --- the figure --------------------------------------------------------------------------------

def plot(accuracy: dict[str, dict], navigation: dict[str, dict[str, dict]], out: Path,
         title: str, smooth: int) -> None:
    runs.use_agg()
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(16, 5.6), layout="constrained",
                             gridspec_kw={"width_ratios": [1, 1.1, 1.1]})
    ax = axes[0]
    for rule in RULES:
        c = accuracy[rule]
        style = runs.agent_style(c["label"])
        ax.plot(c["n"], c["mean"], lw=1.8,
                label=f"MixFS, {RULE_LEGEND[rule]}\n{c['rms'].shape[0]} runs", **style)
        ax.fill_between(c["n"], c["lo"], c["hi"], color=style["color"], alpha=0.2, lw=0)
    ax.set_xscale("log")
    ax.set_yscale("log")
    runs.plain_log_ticks(ax.xaxis)
    runs.plain_log_ticks(ax.yaxis)
    ax.set_xlabel(r"number of samples $N_{smp1}$")
    ax.set_ylabel("RMS of predicted next feature vector (lower is better)")
    ax.set_title("(a) Fig. 2: accuracy on the 1-D system")
    ax.grid(True, which="major", alpha=0.3)
    ax.grid(True, which="minor", alpha=0.1)
    legend = {"loc": "upper center", "bbox_to_anchor": (0.5, -0.13), "fontsize": 8.5,
              "title_fontsize": 8.5}  # below the panels: the curves fill them
    ax.legend(title="mean over runs, 95% bootstrap band", **legend)

    panel_title = {"fig4": "(b) Fig. 4: Dyna-MG, no reward sources",
                   "fig5": "(c) Fig. 5: Dyna-MG with reward sources"}
    for ax, task in zip(axes[1:], ("fig4", "fig5"), strict=True):
        for rule in RULES:
            c = navigation[task][rule]
            style = runs.agent_style(c["label"])
            r, e = c["returns"].shape
            episode = np.arange(1, e + 1)
            planner = c["label"].replace(", autograd", "")  # the rule has its own words
            auc = runs.mean_interval(*c["auc"], "{:.3f}")
            ax.plot(episode, c["mean"], lw=1.4,
                    label=f"{planner}, {RULE_LEGEND[rule]}\n{r} runs, AUC {auc}", **style)
            ax.fill_between(episode, c["lo"], c["hi"], color=style["color"], alpha=0.2, lw=0)
        ax.set_xlim(1, max(c["returns"].shape[1] for c in navigation[task].values()))
        ax.set_xlabel("episode")
        ax.set_title(panel_title[task])
        ax.grid(True, alpha=0.3)
        legend_title = "mean over runs, 95% bootstrap band"
        if smooth > 1:
            legend_title += f"\n(each run's moving average over {smooth} episodes)"
        ax.legend(title=legend_title, **legend)
    axes[1].set_ylabel("return per episode")
    axes[2].sharey(axes[1])
    fig.suptitle(title)
    fig.savefig(out, dpi=runs.DPI)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description="The MixFS update-rule ablation (two-step rule of Alg. 2 against full "
                    "autograd): one figure of Fig. 2's RMS against N_smp1 and Figs. 4 and 5's "
                    "learning curves, with 95% bootstrap bands, and a Markdown table of the RMS "
                    "at N_smp1 = " + ", ".join(map(str, plot_fig2.TABLE_N)) + ", the AUC and "
                    f"the mean return over the last {plot_navigation.LAST} episodes per rule, "
                    "with the paired difference autograd - two-step (runs with the same seed "
                    "and run index share basis and random streams).")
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
    parser.add_argument("--smooth", type=int, default=0, metavar="N",
                        help="show a trailing moving average over N episodes of each learning "
                             "curve (default: off; the table is never smoothed)")
    parser.add_argument("--table-only", action="store_true", help="print the table, no figure")
    args = parser.parse_args(argv)
    if args.smooth < 0:
        parser.error(f"--smooth must be >= 0, got {args.smooth}")
    runs.setup_logging()
    try:
        accuracy = accuracy_panel(args.accuracy)
        navigation = navigation_panels(args.navigation, args.smooth)
        rows = summaries(accuracy, navigation)
    except runs.RunsError as e:
        parser.error(str(e))
    print(table(rows))
    print()
    print(NOTE)
    if not args.table_only:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        plot(accuracy, navigation, args.out, args.title, args.smooth)
        runs.log.info("wrote %s", args.out)


if __name__ == "__main__":
    main()
