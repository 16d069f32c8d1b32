"""The apps' command line, checked before Hydra composes anything, and ``--check``.

``checked`` wraps each app's ``main``: whatever the command line may not say
(``mixfs_torch.refusals``: a group or option the app does not take, a key in no schema, a value
its key's type or rule refuses) exits with status 2, one line each, with no job directory made.
``--help`` lists what the app takes (``options.groups_text``, through Hydra's help template in
``conf/hydra/default.yaml``). ``--check`` checks the job, or every job of a sweep, and runs none
(``mixfs_torch.preflight``). Nothing here imports torch.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from typing import Any

from omegaconf import OmegaConf

from mixfs_torch.options import groups_text
from mixfs_torch.refusals import refusals


def _help_groups(config_name: str) -> str:
    try:
        return groups_text(str(config_name))
    except (ValueError, OSError) as e:  # a config of the user's own: say so, do not fail --help
        return f"(the groups of {config_name} cannot be listed: {e})"


if not OmegaConf.has_resolver("mixfs.groups"):
    OmegaConf.register_new_resolver("mixfs.groups", _help_groups)


# --- the command line -------------------------------------------------------------------------

#: the flag that checks the job, or every job of the sweep, and runs none (``preflight``)
CHECK_FLAG = "--check"


def hydra_arguments(argv: list[str]) -> Any:
    """Hydra's reading of a command line (``overrides``, ``config_name``, ``config_dir``,
    ``multirun``, ``shell_completion``, ...). Hydra has no public parser of its own command
    line, so this is the one place that uses its internal one; ``tests/test_cli.py`` holds what
    it reads, and fails where Hydra changes it."""
    from hydra._internal.utils import get_args_parser

    parsed, _ = get_args_parser().parse_known_args(argv)
    return parsed


def checked(config_name: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """The app's ``main`` (Hydra's ``@hydra.main``), with its command line checked first
    (``refusals``): any refusal is one line on stderr and exit status 2, before Hydra makes a
    job directory."""

    def wrap(main: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(main)
        def run(*args: Any, **kwargs: Any) -> Any:
            if not args and not kwargs:
                _check_only(CHECK_FLAG in sys.argv[1:])
                parsed = hydra_arguments(sys.argv[1:])
                if not parsed.shell_completion:
                    lines = refusals(parsed.config_name or config_name, parsed.overrides,
                                     elsewhere=parsed.config_dir is not None)
                    if lines:
                        sys.stderr.write("".join(f"{line}\n" for line in lines))
                        sys.exit(2)
            return main(*args, **kwargs)

        return run

    return wrap


def _check_only(asked: bool) -> None:
    """``--check`` (``asked``): the command line as a sweep (of one job, without ``-m``) that
    the sweep's check ends before any job starts (``preflight.SweepCheck``)."""
    from mixfs_torch import preflight

    preflight.CHECK_ONLY = asked
    if not asked:
        return
    argv = [a for a in sys.argv[1:] if a != CHECK_FLAG]
    if not {"-m", "--multirun"} & set(argv):
        argv = ["-m", *argv]
    sys.argv[1:] = argv
