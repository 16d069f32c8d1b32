"""``python -m mixfs_torch.analysis VERB ...``: every analysis command behind one entry point.

Each verb is a module of this package with ``DESCRIPTION`` (its ``--help`` text),
``add_arguments(parser)`` (its own options, taken from the shared ones below where they mean
the same) and ``run(args)``, which prints the tables and writes the figures and returns the exit
status (None: 0). A ``SweepError`` from any of them is the command's refusal: one line,
``PROG: error: ...``, status 2; a bad option is argparse's, with the usage (also status 2).
``python -m mixfs_torch.analysis.<module>`` runs the same verb (``alias``).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from pathlib import Path
from typing import Any

from mixfs_torch.analysis.data import SweepError

PROG = "python -m mixfs_torch.analysis"
#: verb -> module of this package
VERBS = {"sweep": "sweep", "fig2": "fig2", "navigation": "navigation", "compare": "compare",
         "paired": "paired", "suite": "suite", "ablation": "ablation",
         "model-error": "model_error", "planning-errors": "planning_errors"}

GROUP_BY_HELP = (
    "comma-separated keys whose values make the rows and curves: keys of the jobs' overrides "
    "as Hydra lists them (alpha, agent, experiment, model), dotted config keys "
    "(model.lambda_x, env.map), or the identity fields agent.planner, agent.model, "
    "agent.update_rule, agent.reward_sources and the parts' code, agent.model_class, "
    "agent.model_source, agent.planner_class, agent.planner_source (an accuracy job's model "
    "and update_rule are agent.model and agent.update_rule); rows always keep agents apart, "
    "two classes, or two sources of one class, included, and jobs that ran the "
    "same agent on the same config are one row whichever key tells them apart. Runs of the "
    "pooled jobs with the same seed and run index are one run (their mean). Default: the keys "
    "the sweep varies, the run keys (seed, first_run, runs, device, ...) excepted")


# --- the options several verbs share ----------------------------------------------------------

def add_dirs(parser: argparse.ArgumentParser, what: str = "jobs") -> None:
    parser.add_argument("dirs", nargs="+", metavar="MULTIRUN_DIR",
                        help=f"Hydra multirun directories (or job directories) of {what}")


def add_group_by(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--group-by", metavar="KEY[,KEY]", help=GROUP_BY_HELP)


def add_episodes(parser: argparse.ArgumentParser) -> None:
    """``--smooth N`` and ``--last N``, of every verb that draws learning curves."""
    parser.add_argument("--smooth", type=int, default=0, metavar="N",
                        help="show a trailing moving average over N episodes of each learning "
                             "curve (default: off; the table is never smoothed)")
    parser.add_argument("--last", type=int, metavar="N",
                        help="episodes at the end that the table's 'last episodes' numbers "
                             "average (default: the jobs' config.last_episodes)")


def add_figure(parser: argparse.ArgumentParser, default: str | None = None,
               title: str = "the figure's title") -> None:
    """``--out PNG`` (written where given, or at ``default``) and ``--title``."""
    parser.add_argument("--out", type=Path, metavar="OUT.png",
                        default=None if default is None else Path(default),
                        help="PNG of the figure" + ("" if default is None
                                                    else f" (default: {default})"))
    parser.add_argument("--title", help=title)


def _checked(args: argparse.Namespace) -> None:
    """What argparse cannot say about the shared options' values."""
    for option in ("smooth", "last"):
        value = getattr(args, option, None)
        if value is not None and value < (0 if option == "smooth" else 1):
            args.parser.error(f"--{option} must be >= {0 if option == 'smooth' else 1}, "
                              f"got {value}")


# --- the entry point --------------------------------------------------------------------------

def parser() -> argparse.ArgumentParser:
    """The entry point's parser, a subcommand per verb."""
    top = argparse.ArgumentParser(
        prog=PROG, description="Tables and figures from finished jobs and sweeps: one verb per "
        "command; `python -m mixfs_torch.analysis VERB --help` for each.")
    verbs = top.add_subparsers(dest="verb", metavar="VERB", required=True)
    for verb, name in VERBS.items():
        module = importlib.import_module(f"mixfs_torch.analysis.{name}")
        sub = verbs.add_parser(verb, help=module.DESCRIPTION.split(". ")[0].rstrip(".") + ".",
                               description=module.DESCRIPTION)
        module.add_arguments(sub)
        sub.set_defaults(verb_run=module.run, parser=sub)
    return top


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv`` (``VERB ...``), run the verb; its exit status."""
    args = parser().parse_args(argv)
    _checked(args)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s: %(message)s")
    try:
        return args.verb_run(args) or 0
    except SweepError as error:
        args.parser.exit(2, f"{args.parser.prog}: error: {error}\n")


def alias(verb: str) -> Any:
    """The ``main`` of the module that runs ``verb``: ``python -m
    mixfs_torch.analysis.<module> ...`` is ``python -m mixfs_torch.analysis VERB ...``."""

    def run(argv: list[str] | None = None) -> int:
        return main([verb, *(sys.argv[1:] if argv is None else argv)])

    run.__doc__ = f"``{PROG} {verb}`` with ``argv``."
    return run
