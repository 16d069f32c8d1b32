"""Two agents of one sweep, run by run: the paired difference second - first.

    python -m mixfs_torch.navigate -m agent=dyna_mixfs,dyna_random_mixfs \\
        reward_sources=false,true hydra.sweep.dir=outputs/multirun/search_control
    python -m mixfs_torch.analysis.paired outputs/multirun/search_control \\
        --pair agent=dyna_mixfs agent=dyna_random_mixfs --by reward_sources

``--pair FIRST SECOND`` names the two by ``key=value[,key=value]`` over the keys ``--group-by``
takes elsewhere: keys of the jobs' overrides (``agent=dyna_mixfs``), dotted config keys
(``model.lambda_x=0.1``) and the identity fields (``agent.planner=dyna_random,
agent.model=mixfs``). Each must select one setting (``sweeps.settings``: an agent with one value
of each key the sweep varies, its seeds' runs pooled; add terms where it selects several).
``--by KEY`` splits every pair by the values of another key and compares the two at each. Runs
are paired by seed and run index (``sweeps.pair_runs``; a run a job dropped pairs by its run
index): two such runs share their basis and their random streams (``mixfs_torch.seeding``), so
their difference removes what they share, and its 95% percentile-bootstrap interval over the
pairs (``mixfs_torch.stats``) is a sharper test than two overlapping intervals. Per pair:
navigation jobs, the AUC (a run's mean return over all episodes) and the mean return over the
last episodes (the jobs' ``config.last_episodes``, or ``--last``); accuracy jobs, the RMS at
N_smp1 = ``--at`` (lower is better); and the pairs in which second is the better. Two classes
are two agents: ``agent.model_class=my_models.ClipMixFS`` selects one. Every job that is not
complete is named under the tables.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from mixfs_torch.analysis import fig2, navigation, style, sweeps

if TYPE_CHECKING:
    from mixfs_torch.analysis import data
from mixfs_torch.analysis.sweep import parse_at
from mixfs_torch.stats import bootstrap_ci

# --- selecting an agent --------------------------------------------------------------------------

ROLES = ("FIRST", "SECOND")  # of --pair's two selectors, as errors name them
SELECTOR_HELP = ("key=value[,key=value]: keys of the jobs' overrides (agent=dyna_mixfs), dotted "
                 "config keys (model.lambda_x=0.1) or identity fields (agent.planner=dyna_mg,"
                 "agent.model=mixfs); the keys --group-by takes")


def value_matches(value: Any, text: str) -> bool:
    """Whether a job's value of a key (``Job.value``) is the selector's ``text``: a string as
    written (or as the same number), a boolean as ``true``/``false``, None as ``null``, a number
    by value, a list or a dict as its JSON."""
    if value is sweeps.UNSET or value is sweeps.DELETED:
        return False
    if isinstance(value, bool):
        return text.lower() == str(value).lower()
    if value is None:
        return text.lower() in ("null", "none")
    if isinstance(value, str) and value == text:
        return True
    if isinstance(value, int | float | str):  # a number, or an override's text of one
        try:
            return float(value) == float(text)
        except ValueError:
            return False
    return sweeps.format_values([value]) == text


@dataclass(frozen=True)
class Selector:
    """``--pair``'s ``key=value[,key=value]``: the jobs whose values of all those keys match."""

    text: str
    terms: tuple[tuple[str, str], ...]

    @classmethod
    def parse(cls, text: str) -> Selector:
        terms = []
        for part in text.split(","):
            key, sep, value = part.partition("=")
            if not sep or not key.strip() or not value.strip():
                raise sweeps.SweepError(f"--pair {text!r}: give key=value[,key=value] "
                                        "(agent.planner=dyna_mg,agent.model=mixfs)")
            terms.append((key.strip(), value.strip()))
        keys = [k for k, _ in terms]
        if len(set(keys)) < len(keys):
            raise sweeps.SweepError(f"--pair {text!r}: a key is given twice")
        return cls(text, tuple(terms))

    @property
    def keys(self) -> list[str]:
        return [k for k, _ in self.terms]

    def select(self, jobs: list[data.Job], role: str, where: str) -> list[data.Job]:
        """The jobs that match; fails, naming the first term that no job matches and the values
        its key has there, where none does."""
        found = jobs
        for i, (key, text) in enumerate(self.terms):
            matched = [j for j in found if value_matches(j.value(key), text)]
            if not matched:
                among = (" among those with " + ",".join(f"{k}={v}" for k, v in self.terms[:i])
                         if i else "")
                values = sweeps.format_values([v for v, _ in sweeps.split_by(found, key)])
                raise sweeps.SweepError(f"{role} {self.text!r} matches no agent{where}: no job "
                                        f"has {key}={text}{among} (their {key}: {values})")
            found = matched
        return found


def one_setting(sweep: sweeps.Sweep, jobs: list[data.Job], selector: Selector, keys: list[str],
                role: str, where: str) -> sweeps.Setting:
    """The one setting (``sweeps.group_settings`` by ``keys``) of the jobs ``selector``
    selects; fails where they make none or several."""
    found = sweeps.group_settings(sweep, keys, selector.select(jobs, role, where))
    if len(found) > 1:
        raise sweeps.SweepError(
            f"{role} {selector.text!r} matches {len(found)} agents{where}: "
            + "; ".join(s.label for s in found)
            + ". Add key=value terms that tell them apart, or split them with --by KEY")
    return found[0]


# --- the paired differences ----------------------------------------------------------------------

@dataclass
class Pair:
    """Two settings compared at one value of ``--by`` (``by``: ``"key=value"``, or "")."""

    first: sweeps.Setting
    second: sweeps.Setting
    selectors: tuple[Selector, Selector]
    by: str
    # per quantity: quantity, first, second, diff (each mean, lo, hi), pairs, better, ties,
    # and the formats of the means (fmt) and of the difference (diff_fmt)
    rows: list[dict]
    runs: tuple[int, int]  # of first and second
    paired: str  # which runs pair up


def quantity_row(quantity: str, first: np.ndarray, second: np.ndarray,
                 lower_is_better: bool) -> dict:
    """The numbers of one quantity given per paired run (``[P]`` each, row ``p`` of one paired
    with row ``p`` of the other): means with their intervals and the paired difference."""
    diff = second - first  # [P]
    lo, hi = bootstrap_ci(diff)
    return {"quantity": quantity, "first": style.mean_ci(first),
            "second": style.mean_ci(second), "diff": (diff.mean(), float(lo), float(hi)),
            "pairs": diff.size, "better": int(np.sum(diff < 0 if lower_is_better else diff > 0)),
            "ties": int(np.sum(diff == 0))}


def compare(first: sweeps.Setting, second: sweeps.Setting, selectors: tuple[Selector, Selector],
            by: str, last: int | None, at: tuple[int, ...]) -> Pair:
    """``second - first`` over their paired runs: the AUC and the mean return over the last
    ``last`` episodes (``None``: the jobs' ``config.last_episodes``) of navigation jobs, the RMS
    at each N_smp1 of ``at`` of accuracy jobs."""
    where = f"{first.label} / {second.label}" + (f" ({by})" if by else "")
    if [id(j) for j in first.jobs] == [id(j) for j in second.jobs]:
        raise sweeps.SweepError(f"{selectors[0].text!r} and {selectors[1].text!r} select the "
                                f"same agent{f' at {by}' if by else ''}: {first.label}")
    accuracy = first.jobs[0].kind == sweeps.ACCURACY
    key = "rms_runs" if accuracy else "returns"
    a, b = first.stack(key), second.stack(key)  # [R_first, T], [R_second, T]
    pairs = sweeps.pair_runs(first, second, key, where)
    if pairs is None:
        raise sweeps.SweepError(f"{where}: no run of one pairs with a run of the other (same "
                                "seed and run index)")
    i, j = pairs
    ids = first.run_ids(key)
    paired = f"by seed and run index, {len(i)} runs ({sweeps.runs_text([ids[k] for k in i])})"
    rows = []
    if accuracy:
        curves = fig2.accuracy_curves([first]) + fig2.accuracy_curves([second])
        n = curves[0]["n"]
        if not np.array_equal(n, curves[1]["n"]):
            raise sweeps.SweepError(f"{where}: the two were evaluated at different n_samples")
        for target in at:
            k = fig2.nearest(curves[0], target)
            quantity = f"RMS at N_smp1 = {target}"
            if n[k] != target:  # not evaluated there: say which N the row is from
                quantity += f" (N={n[k]:g})"
            row = quantity_row(quantity, a[i, k], b[j, k], lower_is_better=True)
            # as the ablation's table: four decimals unless a number is below 1e-3
            row["fmt"] = style.value_format([*row["first"], *row["second"]])
            row["diff_fmt"] = style.value_format(row["diff"])
            rows.append(row)
    else:
        if a.shape[1] != b.shape[1]:
            raise sweeps.SweepError(f"{where}: {a.shape[1]} episodes against {b.shape[1]}; the "
                                    "paired difference needs the same episodes")
        window = min(sweeps.last_episodes(first.jobs + second.jobs, last), a.shape[1])
        rows.append(quantity_row("AUC (mean return, all episodes)", a[i].mean(axis=1),
                                 b[j].mean(axis=1), lower_is_better=False))
        rows.append(quantity_row(f"mean return, last {window} episodes",
                                 a[i, -window:].mean(axis=1), b[j, -window:].mean(axis=1),
                                 lower_is_better=False))
        fmt = navigation.return_format([{"returns": a}, {"returns": b}])
        for row in rows:
            row["fmt"] = row["diff_fmt"] = fmt
    return Pair(first, second, selectors, by, rows, (len(a), len(b)), paired)


def report(pair: Pair) -> str:
    """A pair's heading, what the two are and which runs pair up, and its table."""
    first, second = pair.first, pair.second
    lines = [f"## {first.label} vs {second.label}" + (f", {pair.by}" if pair.by else ""), "",
             f"- first: {first.label} ({pair.selectors[0].text}), {pair.runs[0]} runs",
             f"- second: {second.label} ({pair.selectors[1].text}), {pair.runs[1]} runs",
             f"- paired {pair.paired}", ""]
    body = []
    for r in pair.rows:
        better = f"{r['better']}/{r['pairs']}" + (f" ({r['ties']} ties)" if r["ties"] else "")
        body.append([r["quantity"], style.mean_interval(*r["first"], r["fmt"]),
                     style.mean_interval(*r["second"], r["fmt"]),
                     style.mean_interval(*r["diff"], r["diff_fmt"]), better])
    lines.append(style.markdown_table(
        ["quantity", "first", "second", "second - first (paired)", "second better in"], body,
        right={4}))
    return "\n".join(lines)


NOTE = """\
Mean over the paired runs [95% percentile-bootstrap interval]. Paired: the per-run difference
second - first between runs with the same seed and run index, which share the basis and the
random streams; its interval bootstraps over the pairs, so an interval that excludes 0 is a
difference the runs' spread does not explain. "second better in": pairs in which second has the
higher return or the lower RMS."""


def pairs(sweep: sweeps.Sweep, given: list[tuple[Selector, Selector]], keys: list[str],
          by: str | None, last: int | None, at: tuple[int, ...]) -> list[Pair]:
    """Every ``--pair``, at every value of ``by`` that its two have (each, if by is None, once);
    ``keys`` group the selected jobs into settings (``by`` is never among them)."""
    jobs = sweep.complete()
    found = []
    for selectors in given:
        if by is None:
            parts = [("", jobs)]
        else:  # the values of by that either of the two has
            chosen = {id(j) for s, role in zip(selectors, ROLES, strict=True)
                      for j in s.select(jobs, role, "")}
            parts = [(f"{by}={sweeps.format_values([v])}", part) for v, part
                     in sweeps.split_by([j for j in jobs if id(j) in chosen], by)]
        for where, part in parts:
            at_by = f" with {where}" if where else ""
            first, second = (one_setting(sweep, part, s, keys, role, at_by)
                             for s, role in zip(selectors, ROLES, strict=True))
            found.append(compare(first, second, selectors, where, last, at))
    return found


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m mixfs_torch.analysis.paired",
        description="The paired difference second - first of two agents of one sweep, runs "
                    "paired by seed and run index, with 95% bootstrap intervals over the pairs: "
                    "navigation jobs, the AUC and the mean return over the last episodes (the "
                    "jobs' config.last_episodes, or --last); accuracy jobs, the RMS at the "
                    "N_smp1 of --at; and the pairs in which second is the better.")
    parser.add_argument("dirs", nargs="+", metavar="MULTIRUN_DIR",
                        help="Hydra multirun directories (or job directories), all of "
                             "navigation jobs or all of accuracy jobs")
    parser.add_argument("--pair", nargs=2, action="append", required=True,
                        metavar=("FIRST", "SECOND"),
                        help=f"the two agents, each {SELECTOR_HELP}; each must select one "
                             "setting (at each value of --by); may be given more than once")
    parser.add_argument("--by", metavar="KEY",
                        help="compare every pair at each value of KEY (a key as in --pair, e.g. "
                             "reward_sources: once without and once with reward sources)")
    parser.add_argument("--last", type=int, metavar="N",
                        help="navigation sweeps: the episodes at the end that the 'last "
                             "episodes' numbers average (default: the jobs' "
                             "config.last_episodes)")
    parser.add_argument("--at", metavar="N[,N...]",
                        help="accuracy sweeps: the N_smp1 of the RMS rows (default: "
                             + ",".join(map(str, fig2.TABLE_N)) + ")")
    args = parser.parse_args(argv)
    if args.last is not None and args.last < 1:
        parser.error(f"--last must be >= 1, got {args.last}")
    at = parse_at(parser, args.at)
    sweeps.setup_logging()
    left_out: list[sweeps.LeftOut] = []
    try:
        given = [(Selector.parse(a), Selector.parse(b)) for a, b in args.pair]
        sweep = sweeps.load(args.dirs, left_out=left_out)
        kind, jobs = sweep.kind, sweep.complete()
        if kind == sweeps.NAVIGATION and args.at is not None:
            parser.error("--at is for accuracy sweeps; these are navigation jobs")
        if kind == sweeps.ACCURACY and args.last is not None:
            parser.error("--last is for navigation sweeps; these are accuracy jobs")
        sweeps.check_keys(sweep, jobs, [k for pair in given for s in pair for k in s.keys],
                          "--pair")
        if args.by is not None:
            sweeps.check_keys(sweep, jobs, [args.by], "--by")
            for selector in (s for pair in given for s in pair):
                if args.by in selector.keys:
                    parser.error(f"--by {args.by}: --pair {selector.text!r} fixes it; leave "
                                 f"{args.by} out of the selectors to compare at each value")
        # the keys that vary, seed excepted: a selector picks one setting of them
        keys = [k for k in sweep.swept if k != args.by]
        found = pairs(sweep, given, keys, args.by, args.last, at)
    except sweeps.SweepError as e:
        sweeps.refuse(parser, e)
    print("\n\n".join(map(report, found)))
    print()
    print(NOTE)
    compared = list({id(s): s for p in found for s in (p.first, p.second)}.values())
    averaged = sweeps.averaged_lines(compared, sweep)
    if averaged:
        print()
        print(sweeps.averaged_text(averaged))
    sweeps.print_left_out(left_out, jobs=len(sweep.jobs))


if __name__ == "__main__":
    main()
