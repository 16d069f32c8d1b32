"""``paired``: two agents of one sweep, run by run; and the pairing ``suite`` and ``ablation``
compare by (``differences``)."""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

from mixfs_torch.analysis import cli, data, fig2, style, summaries, sweeps
from mixfs_torch.analysis.sweep import parse_at
from mixfs_torch.identity import PARTS, of_package

DESCRIPTION = (
    "Two agents of one sweep, run by run: the paired difference second - first. Runs pair by "
    "seed and run index (a run a job dropped by its run index): they share their basis and "
    "random streams, so the 95% bootstrap interval of their differences over the pairs is a "
    "sharper test than two overlapping intervals. Navigation jobs: the AUC and the mean return "
    "over the last episodes (the jobs' config.last_episodes, or --last); accuracy jobs: the RMS "
    "at the N_smp1 of --at (lower is better); and the pairs in which second is the better. "
    "Every job that is not complete is named under the tables.")
ROLES = ("FIRST", "SECOND")  # of --pair's two selectors, as errors name them
NOTE = """\
Mean over the paired runs [95% percentile-bootstrap interval]. Paired: the per-run difference
second - first between runs with the same seed and run index, which share the basis and the
random streams; its interval bootstraps over the pairs, so an interval that excludes 0 is a
difference the runs' spread does not explain. "second better in": pairs in which second has the
higher return or the lower RMS."""


def package_agent(identity: dict) -> bool:
    """Whether each part of an agent is the package's class (what ``suite`` and ``ablation``
    compare: a class of one's own is another agent, whatever ``model`` it says)."""
    return all(of_package(identity.get(f"{part}_class")) for part in PARTS)


def differences(first: sweeps.Setting, second: sweeps.Setting, last: int | None,
                at: tuple[int, ...], where: str = "", over_pairs: bool = True
                ) -> tuple[list[dict], list[tuple[int, int]] | None]:
    """Per quantity, ``second - first`` over the runs that pair (``sweeps.pair_runs``), its
    ``diff``, and each one's mean over the pairs (over all its runs if not ``over_pairs``: then
    no pair is no ``diff``, not an error); and the (seed, run) of the pairs. Navigation jobs: the
    AUC and the mean return over the last ``last`` episodes (None: ``config.last_episodes``),
    ``fmt`` that of returns; accuracy jobs: the RMS at each N_smp1 of ``at``, lower is better."""
    where = where or f"{first.label} / {second.label}"
    key = "rms_runs" if first.jobs[0].kind == data.ACCURACY else "returns"
    if key == "rms_runs":
        a, b = fig2.accuracy_curves([first, second])
        if not np.array_equal(a["n"], b["n"]):
            raise data.SweepError(f"{where}: the two were evaluated at different n_samples")
        ks = [(n, summaries.nearest(a["n"], n)) for n in at]
        quantities = [(f"RMS at N_smp1 = {n}" + ("" if a["n"][k] == n else f" (N={a['n'][k]:g})"),
                       a["rms"][:, k], b["rms"][:, k], True) for n, k in ks]
        fmt = ""
    else:
        a, b = first.stack(key), second.stack(key)
        if a.shape[1] != b.shape[1]:
            raise data.SweepError(f"{where}: {a.shape[1]} episodes against {b.shape[1]}; the "
                                  "paired difference needs the same episodes")
        n = min(sweeps.last_episodes(first.jobs + second.jobs, last), a.shape[1])
        quantities = [
            ("AUC (mean return, all episodes)", summaries.auc(a), summaries.auc(b), False),
            (f"mean return, last {n} episodes", summaries.last_mean(a, n)[0],
             summaries.last_mean(b, n)[0], False)]
        fmt = summaries.number_format(np.r_[a.ravel(), b.ravel()], large=100)
    pairs = sweeps.pair_runs(first, second, key, where)
    if pairs is None and over_pairs:
        raise data.SweepError(f"{where}: no run of one pairs with a run of the other (same "
                              "seed and run index)")
    i, j = pairs if pairs is not None else (slice(None), slice(None))
    rows = [{"quantity": name, "runs": (len(x), len(y)), "fmt": fmt,
             "first": summaries.mean_ci(x[i] if over_pairs else x),
             "second": summaries.mean_ci(y[j] if over_pairs else y),
             "diff": pairs and summaries.paired_difference(x[i], y[j], lower_is_better)}
            for name, x, y, lower_is_better in quantities]
    ids = first.run_ids(key)
    return rows, pairs and [ids[k] for k in i]


def interval(values: dict | tuple, fmt: str = "") -> str:
    """A mean and its interval (``paired_difference``'s, or ``mean_ci``'s) as the tables write
    it, in ``fmt`` or, where "", by their own numbers (``summaries.number_format``)."""
    values = (values["mean"], values["lo"], values["hi"]) if isinstance(values, dict) else values
    return summaries.interval(*values, fmt or summaries.number_format(values))


def better(diff: dict) -> str:
    """``3/4 (1 ties)``: the pairs in which second is the better, of all, and the ties."""
    return f"{diff['better']}/{diff['pairs']}" + (f" ({diff['ties']} ties)" if diff["ties"]
                                                   else "")


def matches(value: Any, text: str) -> bool:
    """Whether a job's value of a key (``Job.value``) is a selector's ``text``: as a table writes
    it (``sweeps.format_values``: a string as it is, a list or a dict as its JSON), true, false
    and null (or none) in any case, a number (or an override's text of one) by value."""
    if value is sweeps.UNSET or value is sweeps.DELETED:
        return False
    shown = sweeps.format_values([value])
    if value is None or isinstance(value, bool):
        return text.lower() in {shown, "none" if value is None else shown}
    try:
        return text == shown or isinstance(value, int | float | str) and float(value) == float(text)
    except ValueError:
        return False


def terms(text: str) -> list[tuple[str, str]]:
    """``--pair``'s ``key=value[,key=value]`` as ``(key, value)`` terms."""
    found = [tuple(s.strip() for s in part.partition("=")[::2]) for part in text.split(",")]
    if not all(key and value for key, value in found):
        raise data.SweepError(f"--pair {text!r}: give key=value[,key=value] "
                              "(agent.planner=dyna_mg,agent.model=mixfs)")
    if len(dict(found)) < len(found):
        raise data.SweepError(f"--pair {text!r}: a key is given twice")
    return found


def select(jobs: list[data.Job], text: str, role: str, where: str) -> list[data.Job]:
    """The jobs that match every term of ``text``; fails, naming the first term that none
    matches and the values its key has there, where none does."""
    done: list[str] = []
    for key, value in terms(text):
        matched = [j for j in jobs if matches(j.value(key), value)]
        if not matched:
            among = f" among those with {','.join(done)}" if done else ""
            values = sweeps.format_values([v for v, _ in sweeps.split_by(jobs, key)])
            raise data.SweepError(f"{role} {text!r} matches no agent{where}: no job has "
                                  f"{key}={value}{among} (their {key}: {values})")
        jobs, done = matched, [*done, f"{key}={value}"]
    return jobs


def setting(sweep: data.Sweep, jobs: list[data.Job], keys: list[str], text: str, role: str,
            where: str) -> sweeps.Setting:
    """The one setting (by ``keys``) of the jobs ``text`` selects; fails where they make more."""
    found = sweeps.group_settings(sweep, keys, select(jobs, text, role, where))
    if len(found) > 1:
        raise data.SweepError(f"{role} {text!r} matches {len(found)} agents{where}: "
                              + "; ".join(s.label for s in found) + ". Add key=value terms "
                              "that tell them apart, or split them with --by KEY")
    return found[0]


def report(first: sweeps.Setting, second: sweeps.Setting, rows: list[dict], ids: list,
           by: str, texts: tuple[str, str]) -> str:
    """A pair's heading, what the two are and which runs pair up, and its table."""
    body = []
    for r in rows:
        fmt = r["fmt"] or summaries.number_format([*r["first"], *r["second"]])
        body.append([r["quantity"], interval(r["first"], fmt), interval(r["second"], fmt),
                     interval(r["diff"], r["fmt"]), better(r["diff"])])
    return "\n".join([
        f"## {first.label} vs {second.label}" + (f", {by}" if by else ""), "",
        *(f"- {role}: {s.label} ({text}), {n} runs" for role, s, text, n
          in zip(("first", "second"), (first, second), texts, rows[0]["runs"], strict=True)),
        f"- paired by seed and run index, {len(ids)} runs ({sweeps.runs_text(ids)})", "",
        style.markdown_table(["quantity", "first", "second", "second - first (paired)",
                              "second better in"], body, right={4})])


def add_arguments(parser) -> None:
    cli.add_dirs(parser, "jobs, all of navigation jobs or all of accuracy jobs")
    parser.add_argument(
        "--pair", nargs=2, action="append", required=True, metavar=("FIRST", "SECOND"),
        help="the two agents, each key=value[,key=value] over the keys --group-by takes "
             "(agent=dyna_mixfs, model.lambda_x=0.1, agent.planner=dyna_mg,agent.model=mixfs); "
             "each must select one setting (at each value of --by); may be given more than once")
    parser.add_argument("--by", metavar="KEY", help="compare every pair at each value of KEY "
                        "(a key as in --pair, e.g. reward_sources: without and with them)")
    parser.add_argument("--last", type=int, metavar="N", help="navigation sweeps: the episodes "
                        "the 'last episodes' numbers average (default: config.last_episodes)")
    parser.add_argument("--at", metavar="N[,N...]", help="accuracy sweeps: the N_smp1 of the "
                        f"RMS rows (default: {','.join(map(str, fig2.TABLE_N))})")


def run(args) -> None:
    at, by, left_out = parse_at(args.parser, args.at), args.by, []
    texts = [text for pair in args.pair for text in pair]
    keys = [key for text in texts for key, _ in terms(text)]
    sweep = sweeps.load(args.dirs, left_out=left_out)
    jobs = sweep.complete()
    if sweep.kind == data.NAVIGATION and args.at is not None:
        args.parser.error("--at is for accuracy sweeps; these are navigation jobs")
    if sweep.kind == data.ACCURACY and args.last is not None:
        args.parser.error("--last is for navigation sweeps; these are accuracy jobs")
    sweeps.check_keys(sweep, jobs, keys, "--pair")
    if by is not None:
        sweeps.check_keys(sweep, jobs, [by], "--by")
        for text in (t for t in texts if by in dict(terms(t))):
            args.parser.error(f"--by {by}: --pair {text!r} fixes it; leave {by} out of the "
                              "selectors to compare at each value")
    found, compared = [], {}
    for pair in args.pair:  # at every value of --by that either of the two has
        parts = [("", jobs)]
        if by is not None:
            chosen = [j for text, role in zip(pair, ROLES, strict=True)
                      for j in select(jobs, text, role, "")]
            parts = [(f"{by}={sweeps.format_values([v])}", part) for v, part
                     in sweeps.split_by([j for j in jobs if j in chosen], by)]
        for where, part in parts:
            first, second = (setting(sweep, part, [k for k in sweep.swept if k != by], text,
                                     role, f" with {where}" if where else "")
                             for text, role in zip(pair, ROLES, strict=True))
            if first.jobs == second.jobs:
                raise data.SweepError(f"{pair[0]!r} and {pair[1]!r} select the same agent"
                                      f"{f' at {where}' if where else ''}: {first.label}")
            rows, ids = differences(first, second, args.last, at, f"{first.label} / "
                                    f"{second.label} ({where})" if where else "")
            found.append(report(first, second, rows, ids, where, pair))
            compared.update({id(s): s for s in (first, second)})
    print("\n\n".join(found))
    print()
    print(NOTE)
    sweeps.print_notes(list(compared.values()), sweep, left_out)


main = cli.alias("paired")

if __name__ == "__main__":
    sys.exit(main())
