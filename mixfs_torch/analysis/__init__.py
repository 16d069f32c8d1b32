"""Figures and tables from finished jobs and sweeps, and their results as data.

``load(path)`` gives a sweep's results as one tidy ``pandas.DataFrame`` (a row per job, run and
episode, or per job, run and N_smp1), ``jobs(path)`` one row per job with its status
(``data``). Each module with a figure or a table runs as
``python -m mixfs_torch.analysis.<name>``, and computes from that frame.

Jobs say what they are in ``metrics.json`` (``agent``, ``task``, ``config``); every module here
reads identity from those fields, and makes display labels from them for figures and tables only
(``mixfs_torch.identity.label``).

Modules:

- ``style``: colours and line styles per agent (from its identity fields), the tables'
  row order, Markdown tables, and the mean-with-bootstrap-band plot every figure uses.
- ``data``: the jobs of sweep directories, every one a sweep's record plans with its status
  (a job whose files cannot be read too, ``unreadable``), what each is (its classes and their
  source included) and its label, and the frames of their observations.
- ``sweeps``: the jobs grouped into settings (an agent and the values of the grouping keys,
  ``--group-by``; a run that several jobs of a setting hold counted once), what was left out
  and why, the pairing of two agents' runs by seed and run index, and ``load``'s frame with
  each job's setting. ``sweeps`` imports ``data``, never the other way.
- ``sweep``: any sweep as a table, one row per setting, best first, and its curves::

      python -m mixfs_torch.analysis.sweep outputs/multirun/alpha --plot alpha.png
- ``fig2``: Fig. 2, the models' accuracy on the 1-D system::

      python -m mixfs_torch.analysis.fig2 outputs/multirun/fig2 --out outputs/fig2.png

- ``navigation``: Figs. 4 and 5, learning curves, their table and the value-function figure,
  for the maze and for any control task with a 2-D state box (Mountain Car, a Gymnasium env)::

      python -m mixfs_torch.analysis.navigation outputs/multirun/fig4 --out outputs/fig4.png \\
          --maze outputs/maze_fig4.png
      python -m mixfs_torch.analysis.navigation outputs/multirun/mountain_car \\
          --out mountain_car.png --values mountain_car_values.png

- ``compare``: two navigation sweeps run by run (Fig. 5 against Fig. 4)::

      python -m mixfs_torch.analysis.compare outputs/multirun/fig4 outputs/multirun/fig5

- ``paired``: two agents of one sweep run by run, the paired difference second - first (at each
  value of ``--by``, e.g. without and with reward sources)::

      python -m mixfs_torch.analysis.paired outputs/multirun/search_control \\
          --pair agent=dyna_mixfs agent=dyna_random_mixfs --by reward_sources

- ``suite``: the classic-control suite (``experiment=classic_control``), per task the agents'
  table, the paired differences along MixFS > Simple > Q(0) with their verdicts, and a figure::

      python -m mixfs_torch.analysis.suite outputs/multirun/classic_control \\
          --out outputs/classic_control.png

- ``ablation``: the update-rule ablation, two-step (Alg. 2) against autograd::

      python -m mixfs_torch.analysis.ablation outputs/multirun/abl_acc outputs/multirun/abl_nav \\
          --out outputs/ablation.png

- ``model_error``: one finished job's transition matrix against its task, from its
  ``model_state.pt`` (the summaries per run, the error picture)::

      python -m mixfs_torch.analysis.model_error JOB_DIR --out model_error.png

- ``planning_errors``: which model error predicts planning, the rank correlation of each with
  the AUC over variants, runs and within variants, and its scatter figure::

      python -m mixfs_torch.analysis.planning_errors outputs/multirun/fig4 \\
          outputs/multirun/abl_autograd_nav --structure --out outputs/planning_errors.png
"""


from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["jobs", "load"]

# pandas loads on first use: a job imports this package for its value pictures, and must not
# wait for pandas


def load(paths: str | Path | Iterable[str | Path]) -> pd.DataFrame:
    """The results of the sweep (or job) directories ``paths`` as one tidy frame: a row per
    (job, run, episode) of control jobs, per (job, run, N_smp1) of accuracy jobs, with every
    job's status, identity, label, setting, varying keys and provenance beside (``data``'s
    docstring). A job that cannot be read is there, ``unreadable``, with the file and why; a
    directory without jobs gives a frame without rows."""
    from mixfs_torch.analysis import data, sweeps

    return sweeps.observations(data.read(paths))


def jobs(paths: str | Path | Iterable[str | Path]) -> pd.DataFrame:
    """One row per job of the sweep (or job) directories ``paths``: every job their sweeps
    launched or would launch, with its ``status`` and ``reason``, its overrides, the keys that
    vary, its identity, label and setting, and its provenance."""
    from mixfs_torch.analysis import data, sweeps

    return sweeps.job_rows(data.read(paths))
