"""Which torch code each compiled kernel reproduces, and when a part may step compiled.

A compiled kernel is a second implementation of some torch methods. It may stand in for them
only where the object would run exactly the code the kernel was written against; anywhere else
the torch code runs, and the job says so. ``TWINS`` is the one registry of that: for each class
with a twin, the part of a job it is (``features``, ``q``, ``reward``, ``model``, ``planner``,
``task``, ``agent``, ``records``), every method and class attribute of the torch code the twin
stands for (``FINGERPRINTS`` has the fingerprint of the code it was written against), and the
constructor's settings, each with the values the twin honours.

An object steps compiled (``refusal(obj)`` is None) only where all of this holds:

- its class is exactly the registered one, or a subclass that declares ``compiled_as = Base``
  in its own body (the class whose stepping code it keeps) and overrides none of its members;
- each member is still the object the class was defined with (nothing assigned over it since)
  and its code still has the registered fingerprint, so an edit of ``MixFS.update`` in its
  file counts as much as a subclass's override;
- no attribute of the object itself replaces a member (``model.update = ...``), also after the
  kernels were attached: the part then goes back to torch;
- the constructor takes exactly the registered settings (a new argument is one the twin does
  not know) and each has a value the twin honours (MixFS's ``update_rule`` must be
  ``two_step``, Dyna-MG's ``order`` ``sequential``);
- whatever else of the object its kernels repeat steps compiled too (``Twin.uses``: MixFS's
  kernels evaluate its features' Gaussians).

A class changed in a running process after the kernels were attached is seen at the next
``kernels.attach``; the fused learn checks at every step that the methods it skips are still
their classes' own (``unchanged``).

A fingerprint is a hash of the member's source with its docstrings and comments left out (so
rewording a docstring keeps it); ``python -m mixfs_torch.kernels.twins`` prints every member's
current one, marking those that differ from ``FINGERPRINTS``. Whoever changes a torch method
that has a twin changes the twin to match, then the fingerprint here: ``tests/test_twins.py``
fails until both agree.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib
import inspect
import logging
import textwrap
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

log = logging.getLogger(__name__)

#: a check of one setting: the reason the object's value is not honoured, or None
Check = Callable[[Any], "str | None"]


def _is(attribute: str, value: str) -> Check:
    """The setting ``attribute`` must have the value ``value`` (an enum's, compared by value)."""

    def check(obj: Any) -> str | None:
        got = getattr(obj, attribute)
        got = getattr(got, "value", got)
        return None if got == value else f"{attribute}={got}, and the twin has {value} only"

    return check


@dataclass(frozen=True)
class Twin:
    """The compiled twin of one class.

    Attributes:
        part: what the class is in a job (``metrics.json``'s ``agent.kernels`` key).
        cls: the class, by its dotted path.
        members: each method or class attribute the twin stands for, looked up on the class
            (inherited ones too); ``FINGERPRINTS`` has the code it was written against.
        settings: each argument of the class's constructor, with None (every value honoured)
            or a ``Check`` of the object.
        kernels: the C functions of ``kernels.c`` and ``step.h`` that stand for the members.
        uses: attributes of the object whose code the kernels also repeat (MixFS's kernels
            evaluate its features' Gaussians): each must step compiled too.
    """

    part: str
    cls: str
    members: tuple[str, ...]
    settings: Mapping[str, Check | None]
    kernels: tuple[str, ...] = field(default=())
    uses: tuple[str, ...] = field(default=())

    @property
    def name(self) -> str:
        return self.cls.rsplit(".", 1)[1]


_MODEL = ("__init__", "update", "_transition_columns", "_refresh", "transition_matrix",
          "_where", "_mark_changed", "_catch_up", "forget_cache", "_keeps_matrix",
          "_current_matrix", "complete_cache")
_MIXFS = (*_MODEL, "_next_state", "_state_steps", "_points", "_rate", "_extra_parameters",
          "_params", "_gathered")
_MIXFS_SETTINGS: dict[str, Check | None] = {
    "features": None, "n_actions": None, "alpha": None,
    "update_rule": _is("update_rule", "two_step"), "lambda_x": None, "constrain": None,
    "optimizer": None, "lr": None, "betas": None, "eps": None, "rms_decay": None}

#: every twin, the one place that says what a compiled kernel stands for
TWINS: tuple[Twin, ...] = (
    Twin("features", "mixfs_torch.features.NGnet", ("__init__", "forward", "log_densities"),
         {"centres": None, "covariances": None}, ("features",)),
    Twin("q", "mixfs_torch.agent.q.LinearQ", ("__init__", "act", "values", "update"),
         {"runs": None, "n_actions": None, "n_units": None, "alpha": None, "gamma": None,
          "tau": None, "dtype": None, "device": None}, ("act", "q_update")),
    Twin("reward", "mixfs_torch.models.reward.RewardModel", ("__init__", "update"),
         {"features": None, "n_actions": None, "alpha": None}, ("reward_update",)),
    Twin("model", "mixfs_torch.models.simple.SimpleDynamics", _MODEL,
         {"features": None, "n_actions": None, "alpha": None, "constrain": None},
         ("simple_update", "simple_refresh")),
    Twin("model", "mixfs_torch.models.mixfs.MixFS", _MIXFS, _MIXFS_SETTINGS,
         ("mixfs_update", "mixfs_refresh"), uses=("features",)),
    # MixFS3 passes the optimizer's settings on to MixFS as **optimizer
    Twin("model", "mixfs_torch.models.mixfs.MixFS3", _MIXFS,
         {**{k: v for k, v in _MIXFS_SETTINGS.items()
             if k not in ("lr", "betas", "eps", "rms_decay")}, "a_rate": None},
         ("mixfs_update", "mixfs_refresh"), uses=("features",)),
    Twin("planner", "mixfs_torch.agent.dyna_mg.DynaMG",
         ("__init__", "put", "put_features", "plan", "_offsets", "_sweep_sequential"),
         {"runs": None, "n_units": None, "n_plan": None, "th1": None, "th2": None,
          "gamma": None, "alpha": None, "order": _is("order", "sequential"), "dtype": None,
          "device": None}, ("put_features", "any_queued", "plan")),
    Twin("planner", "mixfs_torch.agent.dyna_random.DynaRandom",
         ("__init__", "put", "put_features", "plan"),
         {"runs": None, "n_units": None, "n_plan": None, "gamma": None, "alpha": None,
          "seed": None, "first_run": None, "generators": None, "dtype": None, "device": None},
         ("random_backups",)),
    Twin("agent", "mixfs_torch.agent.agent.DynaAgent", ("__init__", "learn", "plans"),
         {"q": None, "model": None, "reward": None, "planner": None}, ("dyna_learn",)),
    Twin("task", "mixfs_torch.envs.maze2d.BatchedMaze2D", ("__init__", "step"),
         {"runs": None, "seed": None, "first_run": None, "dtype": None, "device": None,
          "task": None}, ("maze_step",)),
    Twin("records", "mixfs_torch.experiments.control.Rollout",
         ("__init__", "step", "_restart", "_count_slowest"),
         {"setup": None, "episodes": None, "streams": None}, ("record",)),
)

#: the code each twin was written against: ``{class path: {member: fingerprint}}``, as
#: ``python -m mixfs_torch.kernels.twins`` prints it
FINGERPRINTS: dict[str, dict[str, str]] = {
    "mixfs_torch.features.NGnet": {
        "__init__": "19c6fc5beff6",
        "forward": "095b939ba3f9",
        "log_densities": "4c8b763749b4",
    },
    "mixfs_torch.agent.q.LinearQ": {
        "__init__": "0fe83ea55c00",
        "act": "2ed4eefb618e",
        "values": "8f5088da3821",
        "update": "f362c979be58",
    },
    "mixfs_torch.models.reward.RewardModel": {
        "__init__": "de27624d34a5",
        "update": "10798031f5fa",
    },
    "mixfs_torch.models.simple.SimpleDynamics": {
        "__init__": "621ef7cedd82",
        "update": "588fe1f53eb8",
        "_transition_columns": "4053e9bde5e9",
        "_refresh": "68bbd5cd4686",
        "transition_matrix": "e082ab6ed7d4",
        "_where": "a27bb6ec13d3",
        "_mark_changed": "be0216fb7fa2",
        "_catch_up": "274c4c4b812c",
        "forget_cache": "ab19871b6198",
        "_keeps_matrix": "f0755e6418bf",
        "_current_matrix": "fb1c094c5cef",
        "complete_cache": "c6ad860a7612",
    },
    "mixfs_torch.models.mixfs.MixFS": {
        "__init__": "342b9dfc09f1",
        "update": "2ad2fb8cb239",
        "_transition_columns": "a5b23d621dcf",
        "_refresh": "56b7c83cdec2",
        "transition_matrix": "e082ab6ed7d4",
        "_where": "a27bb6ec13d3",
        "_mark_changed": "be0216fb7fa2",
        "_catch_up": "274c4c4b812c",
        "forget_cache": "766ddb139cdd",
        "_keeps_matrix": "3cbc87c7681f",
        "_current_matrix": "88f88734d617",
        "complete_cache": "c6ad860a7612",
        "_next_state": "63b728634b6f",
        "_state_steps": "5571e3340c80",
        "_points": "d729067cf186",
        "_rate": "32ef0ac6f5c3",
        "_extra_parameters": "cf0126e3544c",
        "_params": "554c34a89bc0",
        "_gathered": "15973daf70c7",
    },
    "mixfs_torch.models.mixfs.MixFS3": {
        "__init__": "6b6fad26b977",
        "update": "2ad2fb8cb239",
        "_transition_columns": "a5b23d621dcf",
        "_refresh": "56b7c83cdec2",
        "transition_matrix": "e082ab6ed7d4",
        "_where": "a27bb6ec13d3",
        "_mark_changed": "be0216fb7fa2",
        "_catch_up": "274c4c4b812c",
        "forget_cache": "766ddb139cdd",
        "_keeps_matrix": "3cbc87c7681f",
        "_current_matrix": "88f88734d617",
        "complete_cache": "c6ad860a7612",
        "_next_state": "e42531d9f321",
        "_state_steps": "e444e5fce96b",
        "_points": "311129092573",
        "_rate": "8eaf88f2ae13",
        "_extra_parameters": "c2bb236180e1",
        "_params": "df3591678f73",
        "_gathered": "15973daf70c7",
    },
    "mixfs_torch.agent.dyna_mg.DynaMG": {
        "__init__": "bfd530d90206",
        "put": "aa6247cb686a",
        "put_features": "ec7de201b9ef",
        "plan": "2b723a25fbca",
        "_offsets": "56e85fa27451",
        "_sweep_sequential": "71c8263a1301",
    },
    "mixfs_torch.agent.dyna_random.DynaRandom": {
        "__init__": "1448505e3802",
        "put": "6462793b22a3",
        "put_features": "a44f07b81611",
        "plan": "5671900ef10a",
    },
    "mixfs_torch.agent.agent.DynaAgent": {
        "__init__": "ccb209b201f5",
        "learn": "e02fd560c630",
        "plans": "89175cd81bf8",
    },
    "mixfs_torch.envs.maze2d.BatchedMaze2D": {
        "__init__": "92ff40a02145",
        "step": "e1a35fe476ca",
    },
    "mixfs_torch.experiments.control.Rollout": {
        "__init__": "3378ba528870",
        "step": "fe9201b49394",
        "_restart": "c436d37e8c77",
        "_count_slowest": "aef29a2c08b8",
    },
}

#: ``TWINS`` by class path
BY_CLASS: dict[str, Twin] = {twin.cls: twin for twin in TWINS}
#: what each registered class's members were when the class was made (``has_twin``)
_DEFINED: dict[type, dict[str, Any]] = {}
_MISSING = object()


def _path(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


def has_twin(cls: type) -> type:
    """Class decorator of every class in ``TWINS``: keeps its members as they are made, and
    sends an object whose attribute replaces one back to the torch path (``_replaced``)."""
    twin = BY_CLASS.get(_path(cls))
    if twin is None:
        raise TypeError(f"{_path(cls)} is not in mixfs_torch.kernels.twins.TWINS")
    _DEFINED[cls] = {name: _lookup(cls, name) for name in twin.members}
    if not any(base in _DEFINED for base in cls.__mro__[1:]):
        inherited = cls.__setattr__  # nn.Module's, or object's

        def __setattr__(self: Any, name: str, value: Any) -> None:
            inherited(self, name, value)
            if name in _members_of(type(self)):
                _replaced(self, name)

        cls.__setattr__ = __setattr__
    return cls


def _lookup(cls: type, name: str) -> Any:
    """``name`` as the class has it, from its own body or a base's (a property as such)."""
    for klass in cls.__mro__:
        if name in vars(klass):
            return vars(klass)[name]
    return _MISSING


@functools.cache
def registered_base(cls: type) -> type | None:
    """The nearest class in ``cls``'s bases (itself first) that has a twin."""
    return next((klass for klass in cls.__mro__ if klass in _DEFINED), None)


@functools.cache
def _members_of(cls: type) -> frozenset[str]:
    base = registered_base(cls)
    return frozenset(BY_CLASS[_path(base)].members) if base is not None else frozenset()


def _replaced(obj: Any, name: str) -> None:
    """An attribute of ``obj`` now replaces the member ``name``: the torch path, said once."""
    if obj.__dict__.get("kernels") is not None:
        object.__setattr__(obj, "kernels", None)
        _say(f"{type(obj).__name__} steps on the torch path from now on: an attribute of the "
             f"object replaces {name}")


@functools.cache
def _fingerprint_of(member: Any) -> str | None:
    if isinstance(member, property):
        parts = [member.fget, member.fset, member.fdel]
        prints = [_fingerprint_of(p) for p in parts if p is not None]
        return None if None in prints else _digest("property " + " ".join(prints))
    if isinstance(member, (staticmethod, classmethod)):
        member = member.__func__
    if inspect.isfunction(member):
        try:
            source = inspect.getsource(member)
        except (OSError, TypeError):
            return None  # no source to read: not the code any twin was written against
        tree = ast.parse(textwrap.dedent(source))
        if isinstance(tree.body[0], (ast.FunctionDef, ast.AsyncFunctionDef)):
            tree.body[0].name = "_"  # the code, under whatever name the class gives it
        for node in ast.walk(tree):
            body = getattr(node, "body", None)
            if (isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))
                    and body and isinstance(body[0], ast.Expr)
                    and isinstance(body[0].value, ast.Constant)
                    and isinstance(body[0].value.value, str)):
                node.body = body[1:] or [ast.Pass()]
        return _digest(ast.unparse(tree))
    return _digest(repr(member))


def fingerprint(member: Any) -> str | None:
    """A hash of a method's code (its source without docstrings and comments; a property's
    functions; a class attribute's ``repr``), or None where its source cannot be read."""
    try:
        return _fingerprint_of(member)
    except TypeError:  # unhashable: a class attribute such as a list
        return _digest(repr(member))


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def refusal(obj: Any) -> str | None:
    """Why ``obj`` may not step compiled, or None where it may (see the module's docstring)."""
    cls = type(obj)
    base = registered_base(cls)
    if base is None:
        return f"{cls.__name__} has no compiled twin"
    twin, defined = BY_CLASS[_path(base)], _DEFINED[base]
    if cls is not base:
        if vars(cls).get("compiled_as") is not base:
            return (f"{cls.__name__} is a subclass of {base.__name__}; a subclass that keeps "
                    f"all of {base.__name__}'s stepping code declares compiled_as = "
                    f"{base.__name__}")
        below = cls.__mro__[:cls.__mro__.index(base)]  # the subclass and those between
        changed = [name for name in twin.members if any(name in vars(k) for k in below)]
        if changed:
            return (f"{cls.__name__} declares compiled_as = {base.__name__} but overrides "
                    f"{', '.join(changed)}")
    replaced = [name for name in twin.members if _lookup(base, name) is not defined[name]]
    if replaced:
        return f"{base.__name__}.{', '.join(replaced)} replaced since the class was made"
    registered = FINGERPRINTS.get(twin.cls, {})
    edited = [name for name in twin.members if fingerprint(defined[name]) != registered.get(name)]
    if edited:
        return (f"{base.__name__}.{', '.join(edited)} is not the code its compiled twin was "
                f"written against")
    shadowed = [name for name in twin.members if name in vars(obj)]
    if shadowed:
        return f"an attribute of the object replaces {', '.join(shadowed)}"
    taken = list(inspect.signature(base.__init__).parameters)[1:]
    unknown = [name for name in taken if name not in twin.settings]
    if unknown:
        return f"{base.__name__} takes {', '.join(unknown)}, which its compiled twin does not know"
    for check in twin.settings.values():
        reason = check(obj) if check is not None else None
        if reason is not None:
            return reason
    for name in twin.uses:
        reason = refusal(getattr(obj, name))
        if reason is not None:
            return f"its {name}, whose code its kernels repeat, step on torch ({reason})"
    return None


def unchanged(obj: Any, *names: str) -> bool:
    """Whether the members ``names`` of ``obj``'s class are still those it was made with: a
    check cheap enough for every step, of the methods a compiled call skips (a class changed
    in a running process, after the kernels were attached, is caught there)."""
    base = registered_base(type(obj))
    defined = _DEFINED[base] if base is not None else None
    return defined is not None and all(getattr(type(obj), name) is _bound(defined[name])
                                       for name in names)


def _bound(member: Any) -> Any:
    return member.__func__ if isinstance(member, (staticmethod, classmethod)) else member


def part_of(obj: Any) -> str | None:
    """The part of a job ``obj`` is, as its class's twin says (None: no twin)."""
    base = registered_base(type(obj))
    return None if base is None else BY_CLASS[_path(base)].part


_said: set[str] = set()


def _say(text: str) -> None:
    if text not in _said:
        _said.add(text)
        log.info(text)


def current() -> dict[str, dict[str, str | None]]:
    """Every registered member's fingerprint now, ``{class path: {member: fingerprint}}``."""
    found = {}
    for twin in TWINS:
        module, name = twin.cls.rsplit(".", 1)
        cls = getattr(importlib.import_module(module), name)
        found[twin.cls] = {member: fingerprint(_lookup(cls, member)) for member in twin.members}
    return found


def main() -> None:
    """Print the current fingerprints as ``FINGERPRINTS`` is written, each changed one marked
    with the registered one beside it."""
    now, changed = current(), 0
    print("FINGERPRINTS: dict[str, dict[str, str]] = {")
    for path, members in now.items():
        print(f"    \"{path}\": {{")
        for member, value in members.items():
            registered = FINGERPRINTS.get(path, {}).get(member)
            mark = "" if registered == value else f"  # changed: registered {registered}"
            changed += bool(mark)
            print(f"        \"{member}\": \"{value}\",{mark}")
        print("    },")
    print("}")
    print(f"# {changed} member(s) changed")


if __name__ == "__main__":
    main()
