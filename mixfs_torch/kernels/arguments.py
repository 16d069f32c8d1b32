"""What each compiled kernel takes, and the check of it before any C code runs.

The C functions trust every pointer they are given: a float32 tensor read as doubles gives
numbers from past its end, a tensor of the wrong size makes a kernel write past it. So every
wrapper of ``Kernels`` hands its tensors to ``Checks.check`` first, which raises ``ValueError``
naming the function, the argument, what was expected and what was given, unless each tensor

- has the dtype its C parameter reads (``REAL``: the kernels' float type; ``double``: float64;
  ``i64``: int64; ``u8``: bool),
- lies on the CPU,
- has the shape that the function's other arguments imply, to the last dimension (the sizes
  passed to C, ``R``, ``A``, ``K``, ..., are the ones the check found, never a quotient), and
- is contiguous where the kernel writes it (a non-const C parameter). A tensor it only reads
  may be a view: it is copied, and the copy passed.

``ARGUMENTS`` says it for every exported function that takes arrays, in one line per array:
``name (C parameter) [shape] condition``. The C parameter is given where its name is not the
argument's; its type and whether the kernel writes it are read from the C declaration itself
(``kernels.parameters``), so the two cannot disagree. Shapes are in sizes that the first array
naming one fixes (``...``: any number of dimensions, ``N`` their product), and ``M = D * D + D
+ 1`` (NGnet's monomials) wherever both appear. An array is required unless its line says ``or
None``, or ``if FLAG [and FLAG]``: required where the wrapper raises all those flags (MixFS's
arrays in the fused learn, where its ``model`` is one), and otherwise ignored by the kernel.

Each function's arrays come in three groups. ``held``: the module's own tensors (parameters,
buffers, the records), which stay the same objects for a whole job; they are checked once and
then only seen to be the same objects at the same addresses (``is``, ``data_ptr``), which costs
less than passing them did before. ``per_call``: the tensors of one step (the transition, the
features, the actions), checked at every call. ``made``: what the wrapper allocates itself (in
the shape written), listed so that every pointer of the C function is accounted for.

A call like the last one that passed (the same held arrays, per-call arrays of the same dtypes
and shapes) is checked by straight-line code made from the same declarations (``fast_path``),
which costs half what the argument-by-argument check (``Checks.check_plain``, the definition)
does in Python; anything else goes to the latter.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from operator import is_

import torch

#: each exported function that takes arrays: its held, per-call and made arrays
ARGUMENTS: dict[str, dict[str, tuple[str, ...]]] = {
    "features": {
        "held": ("coefficients (coef) [R, M, K]",),
        "per_call": ("x [R, ..., D]",),
        "made": ("out [R, ..., K]",)},
    "act": {
        "held": ("theta [R, A, K]",),
        "per_call": ("phi [R, K]", "u [R]"),
        "made": ("action [R]",)},
    "q_update": {
        "held": ("theta [R, A, K]",),
        "per_call": ("phi [R, K]", "action [R]", "reward [R]", "phi_next [R, K]", "active [R]"),
        "made": ("delta [R]",)},
    "reward_update": {
        "held": ("b [R, A, K]",),
        "per_call": ("phi [R, K]", "action [R]", "reward [R]", "active [R]")},
    "simple_update": {
        "held": ("F [R, A, K, K]", "F_t (Ft) [R, A, K, K] or None", "stale [R, A]"),
        "per_call": ("phi [R, K]", "action [R]", "phi_next [R, K]", "active [R]"),
        "made": ("feature_sq [R]",)},
    "mixfs_update": {
        "held": ("dF [R, A, K, K]", "W [R, A, D, K]", "d [R, A, D]", "A (Am) [R, A, D, D] or None",
                 "coefficients (coef) [R, M, K]", "stale [R, A]"),
        "per_call": ("x [R, D]", "phi [R, K]", "action [R]", "x_next [R, D]", "phi_next [R, K]",
                     "active [R]"),
        "made": ("feature_sq [R]", "state [R]")},
    "mixfs_refresh": {
        "held": ("dF [R, A, K, K]", "W [R, A, D, K]", "d [R, A, D]", "A (Am) [R, A, D, D] or None",
                 "centres [R, K, D]", "coefficients (coef) [R, M, K]", "stale [R, A]",
                 "recomputed [R, A]", "matrix_t [R, A, K, K]", "behind [R, A]",
                 "partial [R, A]", "ok [R, A, K]")},
    "simple_refresh": {
        "held": ("F [R, A, K, K]", "stale [R, A]", "mirrored [R, A]", "recomputed [R, A]",
                 "matrix [R, A, K, K] if constrain", "matrix_t [R, A, K, K]")},
    "put_features": {
        "held": ("queue [R, K]",),
        "per_call": ("phi [R, K]", "delta [R]", "active [R]")},
    "any_queued": {
        "held": ("queue [R, K]",),
        "per_call": ("active [R]",)},
    "plan": {
        "held": ("theta [R, A, K]", "F [R, A, K, K] or None", "F_t (Ft) [R, A, K, K]",
                 "b [R, A, K]", "queue [R, K]", "updates [R]", "pops [R] or None"),
        "per_call": ("active [R]",)},
    "random_backups": {
        "held": ("theta [R, A, K]", "F_t (Ft) [R, A, K, K]", "b [R, A, K]", "updates [R]"),
        "per_call": ("j [R, n]", "active [R]")},
    "record": {
        "held": ("active [R]", "dropped [R]", "episode [R]", "episode_return [R]",
                 "episode_length [R]", "returns [R, E]", "lengths [R, E]",
                 "terminations [R, E]", "real_steps []", "phi_start [R, K] if phi_next"),
        "per_call": ("reward [R]", "terminated [R]", "truncated [R]", "phi_next [R, K] or None"),
        "made": ("done [R]", "slowest []")},
    "maze_step": {
        # t is the task's, but a new tensor wherever an episode starts again
        "held": ("walls [W, 11]", "task [15]"),
        "per_call": ("t [R]", "position [R, 2]", "action [R]", "active [R]"),
        "made": ("moved [R, 2]", "reward [R]", "terminated [R]", "truncated [R]")},
    "dyna_learn": {
        "held": ("q[0] (theta) [R, A, K]", "reward[0] (b) [R, A, K]",
                 'model["F"] (F) [R, A, K, K]', 'model["W"] (W) [R, A, D, K] if mixfs',
                 'model["d"] (d) [R, A, D] if mixfs', 'model["A"] (Am) [R, A, D, D] or None',
                 'model["coefficients"] (coef) [R, M, K] if mixfs',
                 'model["centres"] (centres) [R, K, D] if mixfs',
                 'model["stale"] (stale) [R, A]', 'model["mirrored"] (mirrored) [R, A] if simple',
                 'model["recomputed"] (recomputed) [R, A]',
                 'model["matrix"] (matrix) [R, A, K, K] if simple and constrain',
                 'model["matrix_t"] (matrix_t) [R, A, K, K]', 'model["behind"] (behind) [R, A]',
                 'model["rows"][0] (partial) [R, A] if mixfs',
                 'model["rows"][1] (ok) [R, A, K] if mixfs',
                 'model["rows"][2] (guess) [R, A, K] if mixfs',
                 'model["rows"][3] (mono) [R, A, M, K] if mixfs',
                 'model["rows"][4] (top) [R, A, K] if mixfs',
                 "planner[0] (queue) [R, K]", "planner[1] (updates) [R]",
                 "sums[0] (sum_feature_sq) [R]", "sums[1] (sum_feature_steps) [R]",
                 "sums[2] (job_feature_sq) [R]", "sums[3] (job_steps) [R]",
                 "sums[4] (job_state) [R]"),
        "per_call": ("tr.x (x) [R, D]", "tr.phi (phi) [R, K]", "tr.action (action) [R]",
                     "tr.reward (reward) [R]", "tr.x_next (x_next) [R, D]",
                     "tr.phi_next (phi_next) [R, K]", "tr.active (active) [R]"),
        "made": ("delta [R]", "feature_sq [R]", "state [R]")},
}

#: the dtype each C type of an array is read as (None: the kernels' float type)
C_TYPES = {"REAL": None, "double": torch.float64, "i64": torch.int64, "u8": torch.bool}

#: sizes that others fix: name -> (the sizes it is made of, how, in words)
RELATIONS = {"M": (("D",), lambda d: d * d + d + 1, "D * D + D + 1")}

_LINE = re.compile(r"(?P<name>\S+)(?: \((?P<param>\w+)\))? \[(?P<dims>[^\]]*)\]"
                   r"(?: (?:(?P<none>or None)|if (?P<flags>\w+(?: and \w+)*)))?")


@dataclass(frozen=True)
class Argument:
    """One array of a kernel: ``name`` as the wrapper's caller gives it, ``param`` the C
    parameter it is passed as, its ``dtype`` (None: the kernels' float type), ``shape`` in sizes
    and ints (``"..."``: any dimensions), whether the kernel writes it, and ``needs``: None
    (always required), ``()`` (may be None) or the flags under which it is required."""

    name: str
    param: str
    dtype: torch.dtype | None
    shape: tuple[str | int, ...]
    written: bool
    needs: tuple[str, ...] | None

    def resolved(self, real: torch.dtype) -> Argument:
        return self if self.dtype is not None else Argument(
            self.name, self.param, real, self.shape, self.written, self.needs)

    def none_ok(self, flags: Sequence[str]) -> bool:
        return self.needs is not None and not (self.needs and set(self.needs) <= set(flags))

    def fixed_shape(self, sizes: dict[str, int]) -> tuple[int, ...] | None:
        """The shape where ``sizes`` fix every dimension (None: some are not fixed yet)."""
        if not all(isinstance(s, int) or s in sizes for s in self.shape):
            return None
        return tuple(s if isinstance(s, int) else sizes[s] for s in self.shape)


def parse(line: str, params: dict[str, tuple[str, bool]]) -> Argument:
    """An ``ARGUMENTS`` line, its dtype and whether it is written from ``params``
    (``C parameter -> (C type, written)``)."""
    match = _LINE.fullmatch(line)
    if match is None:
        raise ValueError(f"not an argument line: {line!r}")
    name, param = match["name"], match["param"] or match["name"]
    if param not in params:
        raise ValueError(f"{line!r}: the C function has no array {param!r}")
    ctype, written = params[param]
    dims = tuple(int(d) if d.isdigit() else d for d in re.split(r",\s*", match["dims"]) if d)
    needs = () if match["none"] else (tuple(match["flags"].split(" and "))
                                      if match["flags"] else None)
    return Argument(name, param, C_TYPES[ctype], dims, written, needs)


@dataclass
class _Held:
    """What a check of a function's held arrays found, kept while they stay the same objects
    at the same addresses: the sizes they fix (and which argument fixed each), and ``expect``,
    per per-call array its dtype, its shape where they fix it (else None) and whether it may
    be None. ``binding``: the per-call arrays that fix sizes of their own; ``calls`` memoizes,
    by those arrays' shapes, the sizes and ``expect`` that they give."""

    flags: Sequence[str]
    objects: tuple
    pointers: list
    sizes: dict[str, int]
    sources: dict[str, str]
    expect: tuple
    binding: tuple[int, ...]
    calls: dict = field(default_factory=dict)
    #: the sizes and ``expect`` of the last call that passed (``fast_path``'s to compare with)
    recent: tuple | None = None


class Checks:
    """The checks of one function's arrays, for one float type (see the module's docstring)."""

    #: how many shapes of the per-call arrays that fix sizes of their own are remembered
    MEMO = 64

    def __init__(self, function: str, held: Sequence[Argument], per_call: Sequence[Argument],
                 made: Sequence[Argument]) -> None:
        self.function, self.held, self.per_call, self.made = function, held, per_call, made
        self._n = len(held)
        self._last: _Held | None = None
        self._fast = fast_path(held, per_call)

    def check(self, tensors: Sequence, flags: Sequence[str] = ()
              ) -> tuple[dict[str, int], list[int | None], list[torch.Tensor] | None]:
        """The sizes, each array's address for C (None for None) and the copies made of views
        (None where there are none; to be kept alive through the call), for ``tensors``: the
        held arrays then the per-call ones, in ``ARGUMENTS``' order; ``flags``: the
        conditions that hold. A call like the last that passed takes the fast path
        (``fast_path``); any other, or one that differs in anything, ``check_plain``."""
        last = self._last
        if last is not None and last.recent is not None:
            try:
                found = self._fast(tensors, flags, last)
            except (AttributeError, RuntimeError):  # not a tensor: the plain check says why
                found = None
            if found is not None:
                return found
        return self.check_plain(tensors, flags)

    def check_plain(self, tensors: Sequence, flags: Sequence[str] = ()
                    ) -> tuple[dict[str, int], list[int | None], list[torch.Tensor] | None]:
        """``check``, argument by argument: the definition, which ``fast_path`` shortens."""
        held, given = tensors[:self._n], tensors[self._n:]
        last = self._last
        try:
            pointers = [None if t is None else t.data_ptr() for t in held]
        except (AttributeError, RuntimeError):  # not a dense tensor: the full check says why
            pointers = None
        copies = None
        if last is None or pointers != last.pointers or flags != last.flags \
                or not all(map(is_, held, last.objects)):
            copies = []
            last = self._check_held(held, flags, copies)
            pointers = list(last.pointers)
        sizes, expect = last.sizes, last.expect
        try:
            if last.binding:
                key = tuple([None if given[i] is None else given[i].shape
                             for i in last.binding])
                found = last.calls.get(key)
                if found is None:
                    found = self._bind_call(last, given)
                    if len(last.calls) < self.MEMO:
                        last.calls[key] = found
                sizes, expect = found
            for (dtype, shape, none_ok), t in zip(expect, given, strict=True):
                if t is not None and t.dtype is dtype and t.is_cpu and t.shape == shape \
                        and t.is_contiguous():
                    pointers.append(t.data_ptr())
                elif t is None and none_ok:
                    pointers.append(None)
                else:  # says what differs, or copies a view that is only read
                    arg = self.per_call[len(pointers) - self._n]
                    if t is None:
                        raise ValueError(self._wrong(arg, t, sizes, last.sources))
                    self._bind(arg, t, dict(sizes), dict(last.sources))
                    t = self._copy(arg, t)
                    copies = [*(copies or ()), t]
                    pointers.append(t.data_ptr())
        except (AttributeError, RuntimeError):  # not a tensor, or not a dense one
            for arg, t in zip(self.per_call, given, strict=True):
                if t is not None:
                    self._bind(arg, t, dict(sizes), dict(last.sources))
            raise
        if last is self._last and not copies:
            last.recent = (sizes, expect)
        return sizes, pointers, copies

    def _bind_call(self, last: _Held, given: Sequence) -> tuple[dict[str, int], tuple]:
        """The full check of the per-call arrays where some fix sizes of their own: the sizes
        with theirs, and what each per-call array is expected to be (as ``_Held.expect``)."""
        sizes, sources = dict(last.sizes), dict(last.sources)
        for arg, (_, _, none_ok), t in zip(self.per_call, last.expect, given, strict=True):
            if t is not None:
                self._bind(arg, t, sizes, sources)
            elif not none_ok:
                raise ValueError(self._wrong(arg, t, sizes, sources))
        return sizes, tuple((dtype, None if t is None else tuple(t.shape), none_ok)
                            for (dtype, _, none_ok), t in zip(last.expect, given, strict=True))

    def _check_held(self, held: Sequence, flags: Sequence[str],
                    copies: list[torch.Tensor]) -> _Held:
        """The full check of the held arrays; the result is kept for the next calls unless a
        view had to be copied (its copy lives for this call alone)."""
        sizes: dict[str, int] = {}
        sources: dict[str, str] = {}
        pointers = []
        for arg, t in zip(self.held, held, strict=True):
            if t is None:
                if not arg.none_ok(flags):
                    raise ValueError(self._wrong(arg, t, sizes, sources))
                pointers.append(None)
                continue
            self._bind(arg, t, sizes, sources)
            if not t.is_contiguous():
                t = self._copy(arg, t)
                copies.append(t)
            pointers.append(t.data_ptr())
        known, binding = set(sizes), []
        for i, arg in enumerate(self.per_call):  # the first to name a size fixes it
            names = {"N" if s == "..." else s for s in arg.shape if isinstance(s, str)}
            if "..." in arg.shape or not names <= known:
                binding.append(i)
                known |= names
        found = _Held(flags, tuple(held), pointers, sizes, sources,
                      tuple((arg.dtype, arg.fixed_shape(sizes), arg.none_ok(flags))
                            for arg in self.per_call), tuple(binding))
        self._last = None if copies else found
        return found

    def _bind(self, arg: Argument, t, sizes: dict[str, int], sources: dict[str, str]) -> None:
        """Check ``t`` against ``arg``, fixing the sizes it is the first to name (in ``sizes``,
        with the argument that fixed each in ``sources``); raises ``ValueError`` otherwise."""
        if not isinstance(t, torch.Tensor) or t.dtype is not arg.dtype or not t.is_cpu \
                or t.layout is not torch.strided:
            raise ValueError(self._wrong(arg, t, sizes, sources))
        dims, shape = arg.shape, tuple(t.shape)
        if "..." in dims:
            at = dims.index("...")
            after = len(dims) - at - 1
            if len(shape) < len(dims) - 1:
                raise ValueError(self._wrong(arg, t, sizes, sources))
            middle = shape[at:len(shape) - after]
            dims = (*dims[:at], "N", *dims[at + 1:])
            shape = (*shape[:at], math.prod(middle), *shape[len(shape) - after:])
        if len(shape) != len(dims):
            raise ValueError(self._wrong(arg, t, sizes, sources))
        for size, value in zip(dims, shape, strict=True):
            if isinstance(size, int) or size in sizes:
                if (size if isinstance(size, int) else sizes[size]) != value:
                    raise ValueError(self._wrong(arg, t, sizes, sources, size))
                continue
            sizes[size], sources[size] = value, arg.name
        for size, (of, rule, words) in RELATIONS.items():
            if size in sizes and all(s in sizes for s in of) \
                    and rule(*(sizes[s] for s in of)) != sizes[size]:
                raise ValueError(
                    f"kernels.{self.function}: {arg.name} does not fit: with "
                    + ", ".join(f"{s} = {sizes[s]} from {sources[s]}" for s in of)
                    + f", {size} must be {words} = {rule(*(sizes[s] for s in of))}, but "
                    f"{sources[size]} has {size} = {sizes[size]}")

    def _copy(self, arg: Argument, t: torch.Tensor) -> torch.Tensor:
        """``t``, which fits ``arg`` but is a view, as a contiguous copy (where it is read)."""
        if arg.written:
            raise ValueError(f"kernels.{self.function}: {arg.name} is written by the kernel, so "
                             f"it must be contiguous; given a view with strides {t.stride()} "
                             f"of shape {list(t.shape)}")
        return t.contiguous()

    def _wrong(self, arg: Argument, t, sizes: dict[str, int], sources: dict[str, str],
               size: str | int | None = None) -> str:
        """The message for ``t`` where ``arg`` was expected (``size``: the size it differs in)."""
        dims = ", ".join(str(s) for s in arg.shape)
        known = [str(s) if isinstance(s, int) or s == "..." else str(sizes.get(s, s))
                 for s in arg.shape]
        shape = f"[{dims}]" + ("" if known == [str(s) for s in arg.shape]
                               else f" = [{', '.join(known)}]")
        dtype = str(arg.dtype).removeprefix("torch.")
        expected = f"a {dtype} tensor {shape} on the CPU"
        if arg.needs is None:
            pass
        elif arg.needs:
            expected += f" (or None unless {' and '.join(arg.needs)})"
        else:
            expected += " or None"
        if t is None:
            given = "None"
        elif isinstance(t, torch.Tensor):
            layout = "" if t.layout is torch.strided else f" ({t.layout})"
            given = (f"a {str(t.dtype).removeprefix('torch.')} tensor {list(t.shape)}{layout} "
                     f"on {t.device}")
        else:
            given = f"a {type(t).__name__}"
        where = f" ({size} = {sizes[size]} from {sources[size]})" \
            if isinstance(size, str) and size in sources else ""
        return f"kernels.{self.function}: {arg.name} must be {expected}{where}; given {given}"


def checks(parameters: dict[str, list[tuple[str, str, bool, bool]]],
           real: torch.dtype) -> dict[str, Checks]:
    """``Checks`` for every function of ``ARGUMENTS``, the C parameters read from
    ``parameters`` (``function -> [(C type, name, pointer, const)]``) and ``REAL`` as ``real``."""
    found = {}
    for function, groups in ARGUMENTS.items():
        params = {name: (ctype, not const) for ctype, name, pointer, const in
                  parameters[function] if pointer}
        args = {group: tuple(parse(line, params).resolved(real) for line in groups.get(group, ()))
                for group in ("held", "per_call", "made")}
        found[function] = Checks(function, args["held"], args["per_call"], args["made"])
    return found


def fast_path(held: Sequence[Argument], per_call: Sequence[Argument]):
    """``Checks.check`` for a call like the last that passed, as straight-line code (a loop
    over the arrays costs twice as much in Python): ``fast(tensors, flags, last)`` gives what
    ``check_plain`` would, or None where anything differs from ``last`` (a ``_Held``): the
    flags, a held array's object or address, or a per-call array's dtype, device, shape
    (``last.recent``'s) or contiguity; ``check_plain`` then decides.

    For ``act`` (``theta``, then ``phi`` and ``u``) it reads::

        def fast(tensors, flags, last):
            h0, c0, c1, = tensors
            objects = last.objects
            if flags != last.flags or h0 is not objects[0]:
                return None
            pointers = [h0.data_ptr()]
            if pointers != last.pointers:
                return None
            sizes, expect = last.recent
            (d0, s0, n0), (d1, s1, n1), = expect
            if not (c0.dtype is d0 and c0.is_cpu and c0.shape == s0 and c0.is_contiguous()):
                return None
            if not (c1.dtype is d1 and c1.is_cpu and c1.shape == s1 and c1.is_contiguous()):
                return None
            pointers += [c0.data_ptr(), c1.data_ptr()]
            return sizes, pointers, None
    """
    h = [f"h{i}" for i in range(len(held))]
    c = [f"c{i}" for i in range(len(per_call))]

    def pointer(name: str, arg: Argument) -> str:
        return f"{name}.data_ptr()" if arg.needs is None else \
            f"None if {name} is None else {name}.data_ptr()"

    fits = "not ({0}.dtype is d{1} and {0}.is_cpu and {0}.shape == s{1} and {0}.is_contiguous())"
    lines = ["def fast(tensors, flags, last):",
             f"    {''.join(name + ', ' for name in h + c)}= tensors",
             "    objects = last.objects",
             "    if flags != last.flags"
             + "".join(f" or {name} is not objects[{i}]" for i, name in enumerate(h)) + ":",
             "        return None",
             f"    pointers = [{', '.join(pointer(n, a) for n, a in zip(h, held, strict=True))}]",
             "    if pointers != last.pointers:",
             "        return None",
             "    sizes, expect = last.recent"]
    if c:
        lines.append(f"    {''.join(f'(d{i}, s{i}, n{i}), ' for i in range(len(c)))}= expect")
    for i, (name, arg) in enumerate(zip(c, per_call, strict=True)):
        if arg.needs is None:
            lines += [f"    if {fits.format(name, i)}:", "        return None"]
        else:
            lines += [f"    if {name} is None:", f"        if not n{i}:", "            return None",
                      f"    elif {fits.format(name, i)}:", "        return None"]
    if c:
        given = ", ".join(pointer(n, a) for n, a in zip(c, per_call, strict=True))
        lines.append(f"    pointers += [{given}]")
    lines.append("    return sizes, pointers, None")
    scope: dict = {}
    exec("\n".join(lines), scope)  # noqa: S102 (the source is the lines above, made here)
    return scope["fast"]
