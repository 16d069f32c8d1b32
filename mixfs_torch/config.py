"""The one validation layer: every config value checked against its rule before any work.

``validate(cfg)`` walks the composed config with its schema (``mixfs_torch.schema``) and checks
every key against the rule the schema gives it, however the value arrived (the yaml, a preset,
the command line, an interpolation from a top-level key). A value that only the components can
judge (a source point of the wrong dimension for the task) is refused by the component's own
check while the job is built, before any work; ``keys(prefix)`` turns that refusal into the same
message, naming the full key. Either way the app shows ``ConfigError``'s lines and exits with
status 2 (``mixfs_torch.app``).

Importing this module does not import torch (``runtime`` imports it when it runs).
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import json
import re
import typing
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import InterpolationResolutionError, MissingMandatoryValue

from mixfs_torch.rules import BadValue

if TYPE_CHECKING:
    import torch


class ConfigError(ValueError):
    """Config values that are not allowed; each line names a key, its value and the rule."""


def _range(start: int, stop: int, step: int = 1) -> list[int]:
    """``${mixfs.range:10,2000,10}`` -> ``[10, 20, ..., 2000]`` (``stop`` included)."""
    return list(range(int(start), int(stop) + 1, int(step)))


if not OmegaConf.has_resolver("mixfs.range"):
    OmegaConf.register_new_resolver("mixfs.range", _range)


def _by_env(env: str, values: dict[str, Any]) -> Any:
    """``${mixfs.by_env:${hydra:runtime.choices.env},{cartpole:100,acrobot:10}}`` -> the value
    of the job's ``env`` option (a preset that sweeps tasks sets a key per task in one place)."""
    if env not in values:
        raise ConfigError(f"this preset sets a value for env={', env='.join(values)} only, not "
                          f"env={env}: give the key on the command line")
    return values[env]


if not OmegaConf.has_resolver("mixfs.by_env"):
    OmegaConf.register_new_resolver("mixfs.by_env", _by_env)


def _plain(value: Any) -> Any:
    return OmegaConf.to_container(value, resolve=True) if isinstance(
        value, (DictConfig, ListConfig)) else value


def refusal(key: str, value: Any, allowed: str, via: str | None = None) -> str:
    """The line that refuses one value: ``config key 'planner.th1' = 5 is not allowed: ...``."""
    source = f" (set by '{via}')" if via else ""
    return f"config key '{key}' = {_plain(value)!r}{source} is not allowed: {allowed}"


_INTERPOLATION = re.compile(r"^\$\{([\w.]+)\}$")


def _schema_of(node: Any) -> type | None:
    kind = OmegaConf.get_type(node) if isinstance(node, DictConfig) else None
    return kind if kind is not None and dataclasses.is_dataclass(kind) else None


def _added(node: DictConfig, schema: type, prefix: str, found: list[str]) -> None:
    """Keys of a composed node that its schema does not have: only ``+key`` and ``++key``
    override add them (Hydra refuses any other), and they would be recorded as if they had been
    used. A plain node (a resumed job's config, as it ran) is not held to today's schema."""
    if OmegaConf.get_type(node) is not schema:
        return
    names = [f.name for f in dataclasses.fields(schema)]
    for key in node.keys():
        if key not in names:
            near = difflib.get_close_matches(str(key), names, n=1, cutoff=0.0)
            found.append(f"config key '{prefix}{key}' is not a key of "
                         f"{prefix.rstrip('.') or 'the config'}"
                         + (f"; the nearest is '{prefix}{near[0]}'" if near else ""))


def _walk(node: DictConfig, schema: type, prefix: str, found: list[str],
          root: DictConfig, here: bool = True) -> None:
    _added(node, schema, prefix, found)
    hints = typing.get_type_hints(schema)
    for f in dataclasses.fields(schema):
        name, full = f.name, prefix + f.name
        if name not in node:
            continue
        try:
            value = node[name]
        except MissingMandatoryValue:
            found.append(f"config key '{full}' has no value (???): give it one")
            continue
        except InterpolationResolutionError as err:  # a resolver's refusal, or a bad reference
            found.append(f"config key '{full}' cannot be resolved: "
                         f"{str(_first_cause(err)).splitlines()[0]}")
            continue
        sub = hints[name] if dataclasses.is_dataclass(hints[name]) else _schema_of(value)
        if sub is not None and isinstance(value, DictConfig):
            _walk(value, sub, f"{full}.", found, root, here)
        mirrored = f.metadata.get("mirrors")
        if mirrored is not None and prefix and mirrored in root:
            source = _plain(root[mirrored])
            if _plain(value) != source:
                found.append(refusal(full, value, f"it is set by '{mirrored}' (= {source!r}): "
                                     f"one value, one key; give {mirrored}={_plain(value)} "
                                     "instead"))
                continue
        rule = f.metadata.get("rule")
        if rule is None:
            continue
        try:
            siblings = {n: _plain(node[n]) for n in rule.needs}
        except MissingMandatoryValue:
            continue  # the sibling is reported on its own
        plain = _plain(value)
        if not rule.ok(plain, here, **siblings):
            found.append(refusal(full, plain, rule.words(plain, **siblings),
                                 _interpolated_from(node, name)))


def _interpolated_from(node: DictConfig, name: str) -> str | None:
    """The key that ``node[name]`` copies (``th1`` for ``${th1}``), the interpolation's text
    for any other, or None where it is a value of its own."""
    if not OmegaConf.is_interpolation(node, name):
        return None
    text = str(OmegaConf.to_container(node, resolve=False)[name])
    match = _INTERPOLATION.match(text)
    return match.group(1) if match else text


def _first_cause(err: BaseException) -> BaseException:
    """The ``ConfigError`` a resolver raised beneath OmegaConf's wrappers, or ``err``."""
    seen = err
    while seen is not None:
        if isinstance(seen, ConfigError):
            return seen
        seen = seen.__cause__ or seen.__context__
    return err


def validate(cfg: DictConfig, schema: type | None = None, here: bool = True) -> None:
    """Check every key of ``cfg`` against its schema's rule; ``ConfigError`` lists each bad one.

    ``schema`` defaults to the config's own structured type; a group node whose type is known
    (composed from its ``*_schema``) is checked against its group's schema. ``here=False``
    checks a job that will run on another machine: a rule that reads this one (a GPU's
    presence) is held to its part that holds anywhere (``Rule.anywhere``).
    """
    schema = schema or _schema_of(cfg)
    if schema is None:
        raise TypeError("validate() needs a structured config (composed with its schema) or "
                        "the schema to check it against")
    found: list[str] = []
    _walk(cfg, schema, "", found, cfg, here)
    _env_of_the_app(cfg, schema, found)
    if found:
        raise ConfigError("\n".join(found))


def _env_of_the_app(cfg: DictConfig, schema: type, found: list[str]) -> None:
    """An ``env`` whose schema the app does not take (``schema.ENVS``: the 1-D system in the
    control app, a control task in the accuracy app), however it was chosen."""
    from mixfs_torch.options import CONF, option_schema
    from mixfs_torch.schema import ENVS

    envs = ENVS.get(schema)
    node = cfg.get("env") if envs else None
    kind = _schema_of(node) if isinstance(node, DictConfig) else None
    if kind is None or kind in envs:
        return
    takes = sorted(n.stem for n in (CONF / "env").glob("*.yaml")
                   if option_schema("env", n.stem) in envs)
    found.append(f"config key 'env' is not allowed: this app takes env={'|'.join(takes)}, "
                 f"not a task of {kind.__name__}")


@contextlib.contextmanager
def keys(prefix: str = "") -> Iterator[None]:
    """Turn a component's ``BadValue`` for argument ``name`` into a ``ConfigError`` naming the
    config key ``prefix + name`` (``keys("planner.")`` around building the planner)."""
    from hydra.errors import InstantiationException

    try:
        yield
    except BadValue as err:
        raise ConfigError(refusal(prefix + err.name, err.value, err.allowed)) from None
    except InstantiationException as err:  # hydra's instantiate wraps what the target raised
        if not isinstance(err.__cause__, BadValue):
            raise
        bad = err.__cause__
        raise ConfigError(refusal(prefix + bad.name, bad.value, bad.allowed)) from None


def scalar(value: Any) -> Any:
    """A config value as one scalar for a table or TensorBoard's HParams: a bool, a number or a
    string as it is, anything else (a list, a dict, null) as its JSON."""
    value = _plain(value)
    return value if isinstance(value, (bool, int, float, str)) else json.dumps(value)


def overridden(cfg: DictConfig, overrides: list[str]) -> dict[str, Any]:
    """The keys a job's overrides set, with the values they have in ``cfg`` (``scalar``); a group
    choice (``model=simple``, ``agent=q0``) by the option's name. Hydra's own keys are left out."""
    values: dict[str, Any] = {}
    for item in overrides:
        key, _, text = item.lstrip("+~").partition("=")
        if key.startswith(("hydra.", "hydra/")) or key == "resume":
            continue
        node = OmegaConf.select(cfg, key, default=None) if "/" not in key else None
        values[key] = scalar(node) if node is not None and not OmegaConf.is_dict(node) else text
    return values


#: torch's intra-op threads before the process's first job set them (torch's own default: the
#: machine's cores, or ``$OMP_NUM_THREADS``), which ``threads: null`` gives every job
_TORCH_THREADS: list[int] = []


def runtime(cfg: DictConfig) -> tuple[torch.device, torch.dtype]:
    """The job's device and dtype; sets torch's intra-op threads to ``cfg.threads``.

    The tensors here are small, so more threads only cost, and parallel jobs on one machine must
    not oversubscribe its cores. ``threads: null`` is torch's own default, the count torch had
    before the process's first job set one, whatever a job before this one in the process asked
    for (and the compiled kernels' one thread: ``kernels.load``).
    """
    import torch

    if not _TORCH_THREADS:
        _TORCH_THREADS.append(torch.get_num_threads())
    torch.set_num_threads(_TORCH_THREADS[0] if cfg.threads is None else cfg.threads)
    return torch.device(cfg.device), getattr(torch, cfg.dtype)
