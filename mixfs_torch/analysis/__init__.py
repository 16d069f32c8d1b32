"""Figures and tables from finished jobs and sweeps, run as ``python -m mixfs_torch.analysis.<name>``.

Jobs say what they are in ``metrics.json`` (``agent``, ``task``, ``config``); every module here
reads identity from those fields, and makes display labels from them for figures only
(``style.label``).
"""
