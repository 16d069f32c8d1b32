"""What a value may be: each rule stated once, in words a user reads when a value breaks it.

A ``Rule`` is a predicate and the phrase that says what it allows (``"a number in [0, 1]"``).
The config schema (``mixfs_torch.schema``) attaches one rule to every key it types; the app
checks a whole config against them before any work (``mixfs_torch.config.validate``), and the
components check their own arguments against the same fields (``check_args``), so a value is
refused in the same words whichever way it arrives: the command line, a preset, or Python.

Nothing here imports torch: the process that launches a sweep composes configs only.
"""

from __future__ import annotations

import importlib
import math
import numbers
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Any


class BadValue(ValueError):
    """A value that breaks its rule: ``name`` (a parameter, or a config key), the value, and what
    is allowed."""

    def __init__(self, name: str, value: Any, allowed: str) -> None:
        self.name, self.value, self.allowed = name, value, allowed
        super().__init__(f"{name} = {value!r} is not allowed: {allowed}")


def is_int(v: Any) -> bool:
    """An integer (a NumPy one too), not a bool."""
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def is_number(v: Any) -> bool:
    """A finite real number (a NumPy one too), not a bool."""
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True)
class Rule:
    """``test(value, **siblings) -> bool`` and the phrase ``allowed`` that says what passes.

    ``needs`` names sibling keys the test reads (``start`` must lie inside ``bound``); they are
    passed as keywords and may appear in ``allowed`` as ``{bound}``. ``outside`` holds values the
    rule refuses, in the config's own spelling (as on the command line), at the defaults of its
    siblings: the tests give each key each of them. ``explain(value, **siblings)``, where given,
    says which part of a refused value is wrong (``walls[1] = 0.5``). ``anywhere``, where given,
    is the part of ``test`` that holds on any machine, for a rule whose test also reads this one
    (a device: whether a GPU is visible): a sweep whose jobs run on other machines is checked
    by it before they start (``mixfs_torch.preflight``), and by ``test`` where each job runs.
    """

    allowed: str
    test: Callable[..., bool]
    outside: tuple[str, ...] = ()
    needs: tuple[str, ...] = ()
    explain: Callable[..., str | None] | None = None
    anywhere: Callable[..., bool] | None = None

    def ok(self, value: Any, here: bool = True, **siblings: Any) -> bool:
        """Whether ``value`` passes; ``here=False``: on any machine (``anywhere``)."""
        test = self.test if here or self.anywhere is None else self.anywhere
        try:
            return bool(test(value, **siblings))
        except (TypeError, ValueError, KeyError, IndexError, ImportError, AttributeError,
                RuntimeError):
            return False

    def words(self, value: Any = None, **siblings: Any) -> str:
        """What the rule allows; with a refused ``value``, also what is wrong with it."""
        words = self.allowed.format(**siblings) if self.needs else self.allowed
        detail = None
        if self.explain is not None:
            try:
                detail = self.explain(value, **siblings)
            except (TypeError, ValueError, KeyError, IndexError):
                detail = None
        return f"{words} ({detail})" if detail else words

    def check(self, name: str, value: Any, **siblings: Any) -> Any:
        """``value``, or ``BadValue`` naming ``name`` where the rule refuses it."""
        if not self.ok(value, **siblings):
            raise BadValue(name, value, self.words(value, **siblings))
        return value


# --- the rules -----------------------------------------------------------------------------------

def number(low: float | None = None, high: float | None = None, *, low_open: bool = False,
           high_open: bool = False) -> Rule:
    """A finite number, optionally bounded: ``number(0, low_open=True)`` is ``> 0``."""
    def test(v: Any) -> bool:
        if not is_number(v):
            return False
        if low is not None and (v <= low if low_open else v < low):
            return False
        return high is None or (v < high if high_open else v <= high)

    if low is not None and high is not None:
        words = (f"a number in {'(' if low_open else '['}{low:g}, {high:g}"
                 f"{')' if high_open else ']'}")
    elif low is not None:
        words = f"a number {'>' if low_open else '>='} {low:g}"
    elif high is not None:
        words = f"a number {'<' if high_open else '<='} {high:g}"
    else:
        words = "a finite number"
    outside = ["nan", "inf"]
    if low is not None:
        outside.append(f"{low:g}" if low_open else f"{low - 1:g}")
    if high is not None:
        outside.append(f"{high:g}" if high_open else f"{high + 1:g}")
    return Rule(words, test, tuple(outside))


def integer(low: int) -> Rule:
    """An integer ``>= low``."""
    return Rule(f"an integer >= {low}", lambda v: is_int(v) and v >= low, (f"{low - 1}",))


def one_of(choices: Iterable[Any]) -> Rule:
    """One of ``choices``: names, or an ``Enum`` whose values are the names."""
    names = [c.value if isinstance(c, Enum) else c for c in choices]
    return Rule(" or ".join(names) if len(names) <= 2 else "one of " + ", ".join(names),
                lambda v: (v.value if isinstance(v, Enum) else v) in names, ("no_such_choice",))


def optional(rule: Rule) -> Rule:
    """``null`` or what ``rule`` allows."""
    return Rule(f"null, or {rule.allowed}", lambda v, **s: v is None or rule.test(v, **s),
                rule.outside, rule.needs)


def importable() -> Rule:
    """A dotted path to a class (``mixfs_torch.models.MixFS``), imported to check it. A refused
    path says why: the module's own error where importing it fails (its ``ImportError`` or
    ``SyntaxError`` line), or what the module lacks."""
    return Rule("the dotted path of an importable class",
                lambda v: _class_problem(v) is None, ("no.such.Class",),
                explain=_class_problem)


def _class_problem(path: Any) -> str | None:
    """Why ``path`` is not the dotted path of an importable class, or None."""
    if not isinstance(path, str):
        return "not a string"
    module, _, name = path.rpartition(".")
    if not module or not name:
        return "a module and a class, such as my_package.my_module.MyClass"
    try:
        found = importlib.import_module(module)
    except Exception as error:  # the module's own error is the reason, whatever it is
        text = str(error)
        if isinstance(error, SyntaxError):
            text = error.msg + (f" ({error.filename}, line {error.lineno})"
                                if error.filename else "")
        return f"importing {module} failed: {type(error).__name__}: {text}"
    if not hasattr(found, name):
        return f"module {module} has no {name}"
    if not isinstance(getattr(found, name), type):
        return f"{path} is not a class"
    return None


def device() -> Rule:
    """``cpu``, ``cuda`` or ``cuda:N``; cuda only where torch sees a GPU (imports torch)."""
    def test(v: Any) -> bool:
        import torch

        dev = torch.device(v)
        if dev.type == "cuda":
            return torch.cuda.is_available() and (dev.index or 0) < torch.cuda.device_count()
        return dev.type == "cpu"

    def anywhere(v: Any) -> bool:
        return isinstance(v, str) and re.fullmatch(r"cpu|cuda(:\d+)?", v) is not None

    return Rule("cpu, or cuda / cuda:N where a GPU is visible", test, ("tpu", "cuda:99"),
                anywhere=anywhere)


def _is_point(p: Any, dim: int | None = None) -> bool:
    return (isinstance(p, Sequence) and not isinstance(p, str) and len(p) >= 1
            and (dim is None or len(p) == dim) and all(is_number(c) for c in p))


def number_pair(low: float, high: float) -> Rule:
    """Two numbers in ``[low, high)`` (Adam's betas)."""
    return Rule(f"two numbers in [{low:g}, {high:g})",
                lambda v: _is_point(v, 2) and all(low <= c < high for c in v),
                ("[0.9]", f"[0.9,{high:g}]"))


def point(dim: int) -> Rule:
    """``dim`` finite numbers."""
    return Rule(f"a point of {dim} finite numbers", lambda v: _is_point(v, dim),
                ("[1]", "[nan,0]"))


def point_inside(bound: str, dim: int) -> Rule:
    """``dim`` numbers in ``[-bound, bound]`` each, ``bound`` a sibling key."""
    return Rule(f"a point of {dim} numbers, each in [-{{{bound}}}, {{{bound}}}]",
                lambda v, **s: _is_point(v, dim) and max(abs(c) for c in v) <= s[bound],
                ("[5,5]", "[0]"), (bound,))


def points(dim: int | None = None) -> Rule:
    """A non-empty list of points of one dimension (``dim``, where given)."""
    coordinates = ["x1", "x2", "..."] if dim is None else [f"x{d + 1}" for d in range(dim)]
    what = "[" + ", ".join(coordinates) + "]"
    return Rule(f"a non-empty list of points {what} of finite numbers, all of one length",
                lambda v: (len(v) >= 1 and all(_is_point(p, dim) for p in v)
                           and len({len(p) for p in v}) == 1),
                ("[]", "[[nan]]"))


def one_per(sibling: str, what: str) -> Rule:
    """A list of finite numbers, one per entry of the sibling list ``sibling``."""
    return Rule(f"a list of finite numbers, one per entry of {sibling} ({what})",
                lambda v, **s: len(v) == len(s[sibling]) and all(is_number(r) for r in v),
                ("[1,2,3]", "[nan]"), (sibling,))


def count_or_counts(low: int) -> Rule:
    """An integer ``>= low`` (one for every axis) or a non-empty list of them (one per axis)."""
    return Rule(f"an integer >= {low} (every axis) or a list of them, one per axis",
                lambda v: (is_int(v) and v >= low) or (
                    not isinstance(v, (str, bytes)) and len(v) >= 1
                    and all(is_int(n) and n >= low for n in v)),
                (f"{low - 1}", "[]", f"[{low - 1}]"))


def optimizer_for(choices: Iterable[Any], free: str) -> Rule:
    """One of ``choices``; any but ``free`` only with the sibling ``update_rule=autograd`` (the
    two-step rule has no optimizer)."""
    names = [c.value if isinstance(c, Enum) else c for c in choices]
    return Rule(f"one of {', '.join(names)}; any but {free} only with update_rule=autograd",
                lambda v, **s: v in names and (v == free or s["update_rule"] == "autograd"),
                ("no_such_choice", "adam"), ("update_rule",))


def text() -> Rule:
    """A non-empty string."""
    return Rule("a non-empty string", lambda v: isinstance(v, str) and v.strip() != "",
                ("''",))


def number_list() -> Rule:
    """``null`` or a non-empty list of finite numbers."""
    return Rule("null, or a non-empty list of finite numbers",
                lambda v: v is None or _is_point(v), ("[]", "[nan]"))


def counts(low: int) -> Rule:
    """A non-empty list of integers ``>= low``."""
    return Rule(f"a non-empty list of integers >= {low}",
                lambda v: len(v) >= 1 and all(is_int(n) and n >= low for n in v),
                ("[]", f"[{low - 1}]"))


def _is_segment(s: Any) -> bool:
    return _is_point(s, 4) and (s[0], s[1]) != (s[2], s[3])


def _through(segment: Sequence[float], point: Sequence[float]) -> bool:
    """Whether ``point`` lies on the segment ``[x1, y1, x2, y2]`` (within round-off)."""
    (ax, ay, bx, by), (px, py) = segment, point
    wx, wy = bx - ax, by - ay
    t = min(1.0, max(0.0, ((px - ax) * wx + (py - ay) * wy) / (wx * wx + wy * wy)))
    return math.hypot(ax + t * wx - px, ay + t * wy - py) <= 1e-9


def segments(maps: dict[str, Any] | None = None) -> Rule:
    """``null`` or a list of wall segments ``[x1, y1, x2, y2]`` of non-zero length; with
    ``maps`` (the named maps), also no wall through the start or the goal's centre, of the walls
    given or, for ``null``, of the sibling ``map``'s (a robot could not leave such a start, nor
    reach such a goal's centre)."""
    needs = ("map", "start", "goal") if maps is not None else ()

    def walls(v: Any, **s: Any) -> Any:
        return maps[s["map"]] if v is None and maps is not None else v

    def test(v: Any, **s: Any) -> bool:
        if v is not None and not all(_is_segment(w) for w in v):
            return False
        points = [s[p] for p in ("start", "goal") if needs and _is_point(s[p], 2)]
        return not points or not any(_through(w, p) for w in walls(v, **s) for p in points)

    def explain(v: Any, **s: Any) -> str | None:
        if v is not None:
            bad = next((i for i, w in enumerate(v) if not _is_segment(w)), None)
            if bad is not None:
                return f"walls[{bad}] = {v[bad]!r}"
        for i, w in enumerate(walls(v, **s) if needs else ()):
            for p, what in (("start", "the start"), ("goal", "the goal's centre")):
                if _is_point(s[p], 2) and _through(w, s[p]):
                    where = f"walls[{i}]" if v is not None else f"map {s['map']!r}'s wall {i}"
                    return f"{where} = {list(w)} passes through {what} {list(s[p])}"
        return None

    words = "null, or a list of [x1, y1, x2, y2] segments of 4 finite numbers each, of " \
            "non-zero length"
    outside = ("[[0,0,0,0]]", "[[0,0,1]]", "[[0,0,1,nan]]")
    if needs:
        words += ", none through the start or the goal's centre"
        outside += ("[[-0.8,-1,-0.8,1]]", "[[0.75,-1,0.75,1]]")  # the default start, goal
    return Rule(words, test, outside, needs, explain)


def below(sibling: str) -> Rule:
    """A finite number below the sibling ``sibling``."""
    return Rule(f"a finite number below {sibling} = {{{sibling}}}",
                lambda v, **s: is_number(v) and v < s[sibling], ("nan", "1e9"), (sibling,))


# --- rules on dataclass fields -------------------------------------------------------------------

def key(rule: Rule | None = None, default: Any = None, *, factory: Callable[[], Any] | None = None,
        required: bool = True, mirrors: str | None = None) -> Any:
    """A dataclass field with ``rule`` in its metadata (the schema's way of saying what a key may
    be). ``required`` fields default to OmegaConf's ``???`` (the yaml gives the value).
    ``mirrors`` names the top-level key a group key copies (``planner.th1`` copies ``th1``):
    one value, one key, so the copy must keep the top-level value."""
    from omegaconf import MISSING

    metadata: dict[str, Any] = {"rule": rule} if rule is not None else {}
    if mirrors is not None:
        metadata["mirrors"] = mirrors
    if factory is not None:
        return field(default_factory=factory, metadata=metadata)
    return field(default=MISSING if required else default, metadata=metadata)


def rule_of(schema: type, name: str) -> Rule | None:
    """The rule of field ``name`` of the dataclass ``schema`` (None if it has none)."""
    return schema.__dataclass_fields__[name].metadata.get("rule")


def same_as(schema: type, name: str, default: Any = None, required: bool = True) -> Any:
    """A field with the rule of ``schema.name``: a top-level key that feeds a group key is held
    to that key's rule, stated there once."""
    return key(rule_of(schema, name), default, required=required)


def check_args(schema: type, **values: Any) -> None:
    """Check a constructor's arguments against the fields of the same name in ``schema``.

    Siblings a rule needs are taken from ``values``; a rule whose siblings were not passed is
    checked without them only if it needs none.
    """
    for name, value in values.items():
        rule = rule_of(schema, name)
        if rule is None:
            continue
        if any(n not in values for n in rule.needs):
            raise TypeError(f"check_args({schema.__name__}, {name}=...) needs "
                            f"{', '.join(rule.needs)} too")
        rule.check(name, value, **{n: values[n] for n in rule.needs})
