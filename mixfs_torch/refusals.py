"""What a command line may not say, found before Hydra composes anything.

A group the app does not take, an option of another app (``env=line1d`` in ``navigate``) and a
key that is in no schema (``alpah=0.05``, and ``+alpah=0.05``, which Hydra would add) are each
one line naming the nearest real key or the options there are (``refusals``), and so is a value
its key's type does not take (``runs=abc``: ``type_refusals``) or that its key's rule refuses
whatever the rest of the config holds (``th1=5``). Keys under an open dictionary that passes
through to user code (``env.kwargs``) and under an option without a schema (a user's own yaml)
stay free. The apps' ``main`` (``cli.checked``) and the sweep's check (``preflight``) use these
lines; nothing here imports torch.
"""

from __future__ import annotations

import dataclasses
import functools
import typing
from typing import Any

from omegaconf import OmegaConf

from mixfs_torch.options import (
    CONF,
    _is_open,
    _known,
    _paths,
    all_keys,
    implied,
    nearest,
    option_schema,
    options,
    primary,
)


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
