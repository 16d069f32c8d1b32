"""Figures and tables from finished jobs and sweeps.

Each module with a figure or a table runs as ``python -m mixfs_torch.analysis.<name>``.

Jobs say what they are in ``metrics.json`` (``agent``, ``task``, ``config``); every module here
reads identity from those fields, and makes display labels from them for figures and tables only
(``style.label``).

Modules:

- ``style``: labels, colours and line styles per agent (from its identity fields), the tables'
  row order, Markdown tables, and the mean-with-bootstrap-band plot every figure uses.
- ``sweeps``: jobs loaded from sweep directories (their overrides, the keys that vary), grouped
  into settings (an agent and the values of the grouping keys, ``--group-by``), what was left
  out and why, and the pairing of two agents' runs by seed and run index.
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

- ``ablation``: the update-rule ablation, two-step (Alg. 2) against autograd::

      python -m mixfs_torch.analysis.ablation outputs/multirun/abl_acc outputs/multirun/abl_nav \\
          --out outputs/ablation.png
"""
