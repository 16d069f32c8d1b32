"""What each app's ``conf/`` holds: its groups, their options and its keys.

The three apps share ``conf/``, but each takes only some of it: the accuracy app the 1-D
system (``env=line1d``) and the presets made for it, the control app the control tasks (``env=
maze2d|mountain_car|gym``), the planners and the agents. An option belongs to an app when the
app's primary config lists its group and, for ``env``, when its schema is one the app takes
(``schema.ENVS``); a preset that sets ``env`` belongs to the apps that take that env, a preset
that does not to every app. Read from the files alone: nothing here composes a config or
imports torch.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import typing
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
