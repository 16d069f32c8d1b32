"""What each app's command line may say: its groups, their options and its keys.

The three apps share ``conf/``, but each takes only some of it: the accuracy app the 1-D
system (``env=line1d``) and the presets made for it, the control app the control tasks (``env=
maze2d|mountain_car|gym``), the planners and the agents. ``--help`` lists what the app takes
(``groups_text``, Hydra's help template in ``conf/hydra/default.yaml``), and ``checked`` looks at
the command line before Hydra composes anything: a group the app does not take, an option of
another app (``env=line1d`` in ``navigate``) and a key that is in no schema (``alpah=0.05``, and
``+alpah=0.05``, which Hydra would add) each exit with status 2, one line each, naming the
nearest real key or the options there are, with no job directory made, and so does a value
its key's type does not take (``runs=abc``: ``type_refusals``) or that its key's rule refuses
whatever the rest of the config holds (``th1=5``). Keys under an open
dictionary that passes through to user code (``env.kwargs``) and under an option without a schema
(a user's own yaml) stay free.

An option belongs to an app when the app's primary config lists its group and, for ``env``,
when its schema is one the app takes (``schema.ENVS``); a preset that sets ``env`` belongs to
the apps that take that env, a preset that does not to every app.

``--check`` checks the job, or every job of a sweep, and runs none (``mixfs_torch.preflight``).

Nothing here imports torch.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import sys
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from mixfs_torch import schema

CONF = Path(__file__).resolve().parents[1] / "conf"


# --- the groups and options of each app -------------------------------------------------------

@functools.cache
def _defaults(path: Path) -> list:
    """The defaults list of a yaml file of ``conf/`` (empty where it has none)."""
    if not path.is_file():
        return []
    return list(OmegaConf.to_container(OmegaConf.load(path)).get("defaults") or [])


@functools.cache
def primary(config_name: str) -> tuple[type, dict[str, str | None]]:
    """The schema of an app's primary config and its groups with their default options
    (``navigate`` is ``control``'s: its defaults list starts with it)."""
    found: dict[str, str | None] = {}
    kind = None
    for entry in _defaults(CONF / f"{config_name}.yaml"):
        if isinstance(entry, str) and entry in schema.PRIMARY:
            kind = schema.PRIMARY[entry]
        elif isinstance(entry, str) and entry != "_self_" and (CONF / f"{entry}.yaml").is_file():
            kind, groups = primary(entry)
            found.update(groups)
        elif isinstance(entry, dict):
            for group, option in entry.items():
                if group != "hydra" and not group.startswith("override "):
                    found[group] = option
    if kind is None:
        raise ValueError(f"conf/{config_name}.yaml names no primary schema")
    return kind, found


def option_schema(group: str, option: str) -> type | None:
    """The schema an option's yaml names in its defaults (``maze2d_schema``,
    ``/env/mountain_car_schema@env``), or that of the option of the same group it starts from
    (``env=cartpole``'s ``/env/gym@env``); None where it names none (a user's own yaml)."""
    for entry in _defaults(CONF / group / f"{option}.yaml"):
        if isinstance(entry, str):
            path, name = entry.split("@", 1)[0], entry.rsplit("/", 1)[-1].split("@", 1)[0]
            if name in schema.GROUPS.get(group, {}):
                return schema.GROUPS[group][name]
            if path in (name, f"/{group}/{name}") and name != option and \
                    (CONF / group / f"{name}.yaml").is_file():
                return option_schema(group, name)
    return None


def implied(group: str, option: str) -> dict[str, str]:
    """The group choices an option makes (``agent=dyna_simple``: ``model=simple``,
    ``planner=dyna_mg``; a preset's ``override /env: maze2d``)."""
    found = {}
    for entry in _defaults(CONF / group / f"{option}.yaml"):
        if isinstance(entry, dict):
            for key, value in entry.items():
                if key.startswith("override /") and isinstance(value, str):
                    found[key.removeprefix("override /")] = value
    return found


@functools.cache
def options(config_name: str, group: str) -> tuple[str, ...]:
    """The options of ``group`` that the app ``config_name`` takes, by name."""
    kind, groups = primary(config_name)
    if group not in groups:
        return ()
    names = sorted(p.stem for p in (CONF / group).glob("*.yaml"))
    if group == "env":
        envs = schema.ENVS[kind]
        return tuple(n for n in names if option_schema("env", n) in envs)
    if group == "experiment":
        envs = options(config_name, "env")
        return tuple(n for n in names if implied("experiment", n).get("env", envs[0]) in envs)
    return tuple(names)


def groups(config_name: str) -> dict[str, tuple[str, ...]]:
    """Every group of the app with the options it takes, by name."""
    return {g: options(config_name, g) for g in sorted(primary(config_name)[1])}


def groups_text(config_name: str) -> str:
    """``--help``'s list of the app's groups: ``env: gym, maze2d, mountain_car`` a line."""
    return "\n".join(f"{g}: {', '.join(names)}" for g, names in groups(config_name).items())


def _help_groups(config_name: str) -> str:
    try:
        return groups_text(str(config_name))
    except (ValueError, OSError) as e:  # a config of the user's own: say so, do not fail --help
        return f"(the groups of {config_name} cannot be listed: {e})"


if not OmegaConf.has_resolver("mixfs.groups"):
    OmegaConf.register_new_resolver("mixfs.groups", _help_groups)


# --- the keys of each app ---------------------------------------------------------------------

def _is_open(kind: Any) -> bool:
    """A field whose values pass through as they are (``Any``, a dict): every key under it."""
    return kind is Any or typing.get_origin(kind) is dict or kind is dict


def _paths(kind: type, prefix: str = "") -> tuple[set[str], set[str]]:
    """The dotted keys of a schema and the open ones among them (``_is_open``)."""
    keys, open_keys = set(), set()
    hints = typing.get_type_hints(kind)
    for f in dataclasses.fields(kind):
        full = prefix + f.name
        keys.add(full)
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint):
            inner, inner_open = _paths(hint, f"{full}.")
            keys |= inner
            open_keys |= inner_open
        elif _is_open(hint):
            open_keys.add(full)
    return keys, open_keys


def _known(kind: type | None, key: str) -> bool:
    if kind is None:  # an option without a schema: its keys are its own
        return True
    keys, open_keys = _paths(kind)
    return key in keys or any(key.startswith(f"{o}.") for o in open_keys)


@functools.cache
def all_keys(config_name: str) -> tuple[str, ...]:
    """Every key the app's schemas know, group keys under each option the app takes."""
    kind, found_groups = primary(config_name)
    keys = {k for k in _paths(kind)[0] if k not in found_groups}
    for group in found_groups:
        for option in options(config_name, group):
            sub = option_schema(group, option)
            if sub is not None:
                keys |= {f"{group}.{k}" for k in _paths(sub)[0]}
    return tuple(sorted(keys))


def nearest(key: str, among: typing.Iterable[str]) -> str | None:
    found = difflib.get_close_matches(key, list(among), n=1, cutoff=0.0)
    return found[0] if found else None


def refusals(config_name: str, overrides: list[str], elsewhere: bool = False) -> list[str]:
    """What is wrong with the command line's ``overrides`` for the app ``config_name``: a line
    for each group it does not take, each option of a group that is not the app's and each key
    that none of its schemas knows; empty where all is well (or where Hydra's parser will say
    what is wrong). With configs ``elsewhere`` too (``--config-dir``, ``hydra.searchpath``), an
    option that no file of ``conf/`` names may be one of theirs, and is left to Hydra."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    try:
        parsed = OverridesParser.create().parse_overrides(overrides)
    except HydraException:
        return []  # Hydra says what is wrong with its own syntax
    try:
        kind, app_groups = primary(config_name)
    except ValueError:  # a primary config of the user's own: Hydra checks its keys
        return []
    app = config_name
    elsewhere = elsewhere or any(o.key_or_group == "hydra.searchpath" for o in parsed)
    lines: list[str] = []
    chosen: dict[str, list[str]] = {}  # the options the command line picks, and what they imply
    for o in parsed:
        if o.is_hydra_override() or o.package is not None or o.key_or_group not in app_groups:
            continue
        values = (list(o.sweep_string_iterator()) if o.is_discrete_sweep()
                  else [] if o.is_sweep_override() or o.is_delete()
                  else ["null" if o.value() is None else str(o.value())])
        for value in values:
            ours = (CONF / o.key_or_group / f"{value}.yaml").is_file()
            if value == "null" or value in options(app, o.key_or_group) or \
                    (elsewhere and not ours):
                chosen.setdefault(o.key_or_group, []).append(value)
                for group, option in implied(o.key_or_group, value).items():
                    chosen.setdefault(group, []).append(option)
            else:
                lines.append(f"{o.key_or_group}={value} is not an option of {app}: "
                             f"{o.key_or_group} takes "
                             f"{', '.join(options(app, o.key_or_group)) or 'none'}")
    for o in parsed:
        key = o.key_or_group
        if o.is_hydra_override() or o.package is not None or key in app_groups:
            continue
        given = o.input_line or key
        group, _, rest = key.partition(".")
        if "/" in key or (not rest and (CONF / key).is_dir()):  # another app's group
            lines.append(f"{given!r}: {key.split('/')[0]} is not a group of {app}; its groups "
                         f"are {', '.join(sorted(app_groups))}")
            continue
        where, among = app, all_keys(app)
        if group in app_groups and rest:
            picked = chosen.get(group)
            candidates = [c for c in (picked or options(app, group)) if c != "null"]
            lacking = [c for c in candidates if not _known(option_schema(group, c), rest)]
            if not lacking or (not picked and len(lacking) < len(candidates)):
                continue  # known (or known to some option: composing decides)
            if picked:
                where = f"{group}={lacking[0]}"
                among = [f"{group}.{k}" for k in _paths(option_schema(group, lacking[0]))[0]]
        elif _known(kind, key):
            continue
        near = nearest(key, among)
        lines.append(f"config key {key!r} (in {given!r}) is not a key of {where}"
                     + (f"; the nearest is {near!r}" if near else ""))
    return lines + type_refusals(config_name, parsed, rules=True)


# --- the types of the values ------------------------------------------------------------------

def type_refusals(config_name: str, parsed: list, rules: bool = False) -> list[str]:
    """A line for each value of the parsed overrides that its key's type does not take
    (``runs=abc``, ``episodes=1.5``, ``alpha=fast``; each value of a sweep), in the words of
    the key's rule where it has one: the same line as any other refused value, where Hydra's
    own composition would stop with its several lines of ``Error merging override``. Keys that
    no schema of the app types (an open dictionary, a config of one's own) are left alone.
    ``rules``: also each plain value that its key's rule refuses whatever the rest of the
    config holds (``th1=5``; ``_rule_refusal``), as the command line's check before Hydra."""
    try:
        kind, app_groups = primary(config_name)
    except ValueError:
        return []
    chosen: dict[str, list[str]] = {}
    for o in parsed:
        if o.key_or_group in app_groups and o.package is None and not o.is_sweep_override() \
                and not o.is_delete() and o.value() is not None:
            chosen.setdefault(o.key_or_group, []).append(str(o.value()))
            for group, option in implied(o.key_or_group, str(o.value())).items():
                chosen.setdefault(group, []).append(option)
    lines = []
    for o in parsed:
        if o.is_hydra_override() or o.package is not None or o.is_delete() or o.is_add() \
                or o.key_or_group in app_groups:
            continue
        owner = _owner(config_name, kind, o.key_or_group, chosen)
        if owner is None:
            continue
        values = (list(o.sweep_iterator()) if o.is_discrete_sweep()
                  else [] if o.is_sweep_override() else [o.value()])
        for value in values:
            if not _takes(*owner, value):
                where = f" (in {o.input_line!r})" if o.is_sweep_override() else ""
                lines.append(f"config key {o.key_or_group!r} = {value!r}{where} is not "
                             f"allowed: {_type_words(*owner)}")
            elif rules and not o.is_sweep_override() and _chosen(o.key_or_group, app_groups,
                                                                 chosen):
                line = _rule_refusal(o.key_or_group, *owner, value)
                lines += [line] if line else []
    return lines


def _chosen(key: str, app_groups: Any, chosen: dict[str, list[str]]) -> bool:
    """Whether the schema of ``key`` is known before composing: a key of the primary config,
    or of a group whose one option the command line names (or implies)."""
    head, _, rest = key.partition(".")
    return not rest or head not in app_groups or len(set(chosen.get(head, ()))) == 1


def _rule_refusal(key: str, kind: type, name: str, value: Any) -> str | None:
    """The line that the job's own check (``config.validate``) would give a command-line value
    that its key's rule refuses on any machine, so that the value is refused before Hydra
    composes the config (two compositions, about half a second); None where the rule passes
    it, or where only the composed config can judge it: a rule that reads sibling keys, a key
    set by another (``mirrors``), an interpolation. A value that passes here is still checked
    by the job with the rest of its config."""
    from mixfs_torch.config import _plain, refusal

    field = kind.__dataclass_fields__[name]
    rule = field.metadata.get("rule")
    if rule is None or rule.needs or field.metadata.get("mirrors") or (
            isinstance(value, str) and "${" in value):
        return None
    OmegaConf.update(_blank(kind), name, value, merge=True)  # as the job's config holds it
    typed = _plain(_blank(kind)[name])
    return None if rule.ok(typed, here=False) else refusal(key, typed, rule.words(typed))


def _owner(config_name: str, kind: type, key: str,
           chosen: dict[str, list[str]]) -> tuple[type, str] | None:
    """The schema that types ``key``'s last part and that part's name, following the group
    options chosen (else the first of the app's options that has the key); None where no
    schema types it."""
    head, _, rest = key.partition(".")
    fields = {f.name: f for f in dataclasses.fields(kind)}
    if head not in fields:
        return None
    if not rest:
        return kind, head
    hint = typing.get_type_hints(kind)[head]
    if dataclasses.is_dataclass(hint):
        return _owner(config_name, hint, rest, {})
    if head not in primary(config_name)[1]:
        return None
    for option in chosen.get(head) or options(config_name, head):
        sub = option_schema(head, option)
        found = None if sub is None else _owner(config_name, sub, rest, {})
        if found is not None:
            return found
    return None


@functools.cache
def _blank(kind: type) -> Any:
    """A structured config of ``kind`` to try values on (a value is read back only right after
    it is set: the value as the field's type holds it)."""
    return OmegaConf.structured(kind)


def _takes(kind: type, name: str, value: Any) -> bool:
    """Whether OmegaConf takes ``value`` for field ``name`` of ``kind`` (its type, not its
    rule): as Hydra sets an override's value."""
    hint = typing.get_type_hints(kind)[name]
    if _is_open(hint) or dataclasses.is_dataclass(hint):
        return True
    from omegaconf.errors import ValidationError

    try:
        OmegaConf.update(_blank(kind), name, value, merge=True)
    except ValidationError:
        return False
    return True


def _type_words(kind: type, name: str) -> str:
    """What field ``name`` of ``kind`` takes: its rule's words (where they need no sibling's
    value), else its type's."""
    rule = kind.__dataclass_fields__[name].metadata.get("rule")
    if rule is not None and not rule.needs:
        return rule.words()
    return _hint_words(typing.get_type_hints(kind)[name])


#: what a value of each type is, one and several
_TYPE_WORDS = {bool: ("true or false", "true or false values"), int: ("an integer", "integers"),
               float: ("a number", "numbers"), str: ("a string", "strings")}


def _hint_words(hint: Any) -> str:
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if typing.get_origin(hint) is typing.Union:
        return f"null, or {_hint_words(args[0])}"
    if typing.get_origin(hint) is list:
        return f"a list of {_TYPE_WORDS[args[0]][1]}" if args and args[0] in _TYPE_WORDS \
            else "a list"
    return _TYPE_WORDS[hint][0] if hint in _TYPE_WORDS else f"a {getattr(hint, '__name__', hint)}"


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
