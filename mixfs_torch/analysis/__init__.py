"""Figures and tables from finished jobs and sweeps, and their results as data.

``python -m mixfs_torch.analysis VERB DIR ...`` (``cli``; ``VERB --help`` for each):

- ``sweep``: any sweep as a table, one row per setting, best first, and its curves.
- ``fig2``: Fig. 2, the models' accuracy on the 1-D system.
- ``navigation``: Figs. 4 and 5, the learning curves, their table and the value functions.
- ``compare``: two navigation sweeps agent by agent, run by run (Fig. 5 against Fig. 4).
- ``paired``: two agents of one sweep run by run, the paired difference second - first.
- ``suite``: the classic-control suite, per task the agents and their paired differences.
- ``ablation``: the update-rule ablation, two-step (Alg. 2) against autograd.
- ``model-error``: one job's transition matrix against its task, from its ``model_state.pt``.
- ``planning-errors``: which model error predicts planning, by rank correlation.

``python -m mixfs_torch.analysis.<module>`` (``sweep``, ..., ``model_error``,
``planning_errors``) runs the same verb. ``load(DIR)`` gives a sweep's results as one tidy
frame, ``jobs(DIR)`` a row per job with its status (``data``); the jobs are read by ``data``
and grouped into the tables' rows by ``sweeps``.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["jobs", "load"]


def load(paths: str | Path | Iterable[str | Path]) -> pd.DataFrame:
    """The results of the sweep (or job) directories ``paths`` as one tidy frame (``data``): a
    row per job, run and episode (or N_smp1); a directory without jobs gives no rows."""
    from mixfs_torch.analysis import data, sweeps  # pandas on first use: jobs import this

    return sweeps.observations(data.read(paths))


def jobs(paths: str | Path | Iterable[str | Path]) -> pd.DataFrame:
    """One row per job the sweeps of ``paths`` launched or would launch, with its status."""
    from mixfs_torch.analysis import data, sweeps

    return sweeps.job_rows(data.read(paths))
