"""Every compiled kernel's wrapper checks its arguments before any C code runs
(``mixfs_torch.kernels.arguments``).

Each exported C function that takes arrays has a case here: valid arguments of small sizes,
its wrapper's call and the flags the wrapper raises (``CASES``; a new export without one fails
``test_every_exported_array_is_declared_and_has_a_case``). Each argument in turn is then given
two wrong dtypes, each size that another argument fixes one larger, a dimension more, another
device, a sparse layout, a list and (where it is required) None, and each argument the kernel
writes a non-contiguous view: every call must raise ``ValueError`` naming the function and the
argument. A check that let one through would run C on it, which may kill the interpreter, so
those calls run in a process of their own (``wrong_calls``), and the test asks that it
finishes.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import torch

from mixfs_torch import kernels
from mixfs_torch.envs.maze2d import BatchedMaze2D
from mixfs_torch.kernels import arguments
from mixfs_torch.models.base import Transition

# every test here needs the compiled kernels (skipped where no C compiler builds them)
pytestmark = pytest.mark.usefixtures("compiled_kernels")

#: the sizes of every case: runs, actions, units, state dimensions, episodes, random draws, and
#: the states per run that the features take at once
SIZES = {"R": 2, "A": 3, "K": 5, "D": 2, "M": 7, "E": 4, "n": 3, "N": 3}
#: a dtype of the same kind and another size, and one of the same size and another kind
WRONG = {torch.float64: (torch.float32, torch.int64), torch.float32: (torch.float64, torch.int32),
         torch.int64: (torch.int32, torch.float64), torch.bool: (torch.uint8, torch.int8)}


@dataclass(frozen=True)
class Case:
    """A function's valid call: ``call(kernels, arrays)`` with ``arrays`` by their names in
    ``arguments.ARGUMENTS``, the flags its wrapper raises, and the arrays it takes as None."""

    function: str
    call: Callable[[Any, dict[str, torch.Tensor | None]], Any]
    flags: tuple[str, ...] = ()
    absent: tuple[str, ...] = ()


def by_name(function: str, **scalars: Any) -> Callable:
    """The wrapper called with each array as the keyword of its name, and ``scalars``."""
    return lambda k, a: getattr(k, function)(**a, **scalars)


def learn(kind: int, constrain: bool) -> Callable:
    """``Kernels.dyna_learn``'s call, its nested arguments made of the arrays by their names."""
    def call(k, a):
        model = {"kind": kind, "constrain": constrain, "alpha": 0.1, "a_rate": 0.05,
                 "rows": tuple(a[f'model["rows"][{i}]'] for i in range(5)),
                 **{name[7:-2]: t for name, t in a.items()
                    if name.startswith('model["') and "rows" not in name}}
        tr = Transition(**{name[3:]: t for name, t in a.items() if name.startswith("tr.")})
        return k.dyna_learn(tr, (a["q[0]"], 0.1, 0.9), (a["reward[0]"], 0.1), model,
                            (a["planner[0]"], a["planner[1]"], 3, 0.05, 0.05, 0.9, 0.1),
                            tuple(a[f"sums[{i}]"] for i in range(5)))
    return call


MIXFS_ONLY = tuple(f'model["{n}"]' for n in ("W", "d", "A", "coefficients", "centres")) + tuple(
    f'model["rows"][{i}]' for i in range(5))

CASES = {
    "features": Case("features", by_name("features")),
    "act": Case("act", by_name("act", tau=0.5)),
    "q_update": Case("q_update", by_name("q_update", alpha=0.1, gamma=0.9)),
    "reward_update": Case("reward_update", by_name("reward_update", alpha=0.1)),
    "simple_update": Case("simple_update", by_name("simple_update", alpha=0.1)),
    "mixfs_update": Case("mixfs_update", by_name("mixfs_update", alpha=0.1, a_rate=0.05)),
    "mixfs_refresh": Case("mixfs_refresh", by_name("mixfs_refresh", constrain=True)),
    "simple_refresh": Case("simple_refresh", by_name("simple_refresh", constrain=True),
                           flags=("constrain",)),
    "put_features": Case("put_features", by_name("put_features", th1=0.05)),
    "any_queued": Case("any_queued", by_name("any_queued")),
    "plan": Case("plan", by_name("plan", n_plan=3, th2=0.05, gamma=0.9, alpha=0.1)),
    "random_backups": Case("random_backups", by_name("random_backups", gamma=0.9, alpha=0.1)),
    "record": Case("record", by_name("record"), flags=("phi_next",)),
    "maze_step": Case("maze_step", by_name("maze_step", n_substeps=10, max_steps=100)),
    "dyna_learn": Case("dyna_learn", learn(1, True), flags=("mixfs", "constrain"),
                       absent=('model["mirrored"]', 'model["matrix"]')),
    "dyna_learn, Simple": Case("dyna_learn", learn(0, True), flags=("simple", "constrain"),
                               absent=MIXFS_ONLY),
}


def declared(function: str, dtype: torch.dtype) -> list[arguments.Argument]:
    """The held then the per-call arrays of ``function``, as its ``Kernels`` checks them."""
    checks = arguments.checks(kernels.parameters(), dtype)[function]
    return [*checks.held, *checks.per_call]


def valid(case: Case, dtype: torch.dtype) -> dict[str, torch.Tensor | None]:
    """Arrays that fit ``case``: random reals in [0, 0.5), zero indices, runs active, pairs
    stale and episodes ended; the maze's own walls and task."""
    g = torch.Generator().manual_seed(0)
    maze = BatchedMaze2D(SIZES["R"])
    sizes = {**SIZES, "W": maze._wall_table.shape[0]}
    found: dict[str, torch.Tensor | None] = {}
    for arg in declared(case.function, dtype):
        shape = [sizes[s] if isinstance(s, str) else s for s in arg.shape if s != "..."]
        if "..." in arg.shape:
            shape.insert(arg.shape.index("..."), sizes["N"])
        if arg.name in case.absent:
            found[arg.name] = None
        elif arg.name in ("walls", "task"):
            found[arg.name] = maze._wall_table if arg.name == "walls" else maze._task_table
        elif arg.dtype.is_floating_point:
            found[arg.name] = torch.rand(shape, generator=g, dtype=arg.dtype) * 0.5
        elif arg.dtype is torch.bool:
            on = arg.name.endswith(("active", "stale", '"stale"]', "terminated"))
            found[arg.name] = torch.full(shape, on, dtype=torch.bool)
        else:
            found[arg.name] = torch.zeros(shape, dtype=arg.dtype)
    return found


def wrong_sizes(case: Case, arrays: dict, arg: arguments.Argument,
                dtype: torch.dtype) -> list[torch.Tensor]:
    """``arrays[arg.name]`` with each size that another array fixes (or a fixed one) one
    larger, and with a dimension more; a 0-d array as one of shape [1]."""
    t = arrays[arg.name]
    if t.dim() == 0:
        return [t.reshape(1)]
    others = [a for a in declared(case.function, dtype)
              if a.name != arg.name and arrays.get(a.name) is not None]
    named = {s for a in others for s in a.shape} | {"M", "D"}  # M = D * D + D + 1 ties them
    found = [t.unsqueeze(0)]
    for at, size in enumerate(arg.shape):
        if size != "..." and (isinstance(size, int) or size in named):
            bigger = list(t.shape)
            after_dots = "..." in arg.shape and at > arg.shape.index("...")
            bigger[at - len(arg.shape) if after_dots else at] += 1
            found.append(torch.zeros(bigger, dtype=t.dtype))
    return found


def variants(case: Case, arrays: dict, dtype: torch.dtype) -> list[tuple[str, str, dict]]:
    """``(argument, what is wrong, arrays)`` for every wrong argument of ``case``."""
    found = []
    for arg in declared(case.function, dtype):
        t = arrays[arg.name]
        if t is None:
            continue
        wrong = [(f"dtype {d}", torch.zeros(t.shape, dtype=d)) for d in WRONG[t.dtype]]
        wrong += [(f"shape {list(w.shape)}", w) for w in wrong_sizes(case, arrays, arg, dtype)]
        wrong.append(("on the meta device", torch.empty(t.shape, dtype=t.dtype, device="meta")))
        if t.dim():
            wrong.append(("sparse", t.to_sparse()))
        wrong.append(("a list", t.tolist()))
        if arg.needs is None or (arg.needs and set(arg.needs) <= set(case.flags)):
            wrong.append(("None", None))
        if arg.written and t.numel() > 1:
            wrong.append(("a view", torch.zeros(*t.shape, 2, dtype=t.dtype)[..., 0]))
        found += [(arg.name, what, {**arrays, arg.name: w}) for what, w in wrong]
    return found


def same(a: Any, b: Any) -> bool:
    """Whether two wrappers' results are equal (tensors exactly, in tuples, or plain values)."""
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and torch.equal(a, b)
    if isinstance(a, tuple):
        return isinstance(b, tuple) and len(a) == len(b) and all(map(same, a, b))
    return a == b


def wrong_calls(dtype: torch.dtype) -> list[dict[str, str]]:
    """Every case's valid call and then every wrong one, with the kernels of ``dtype``: what
    each raised (``"-"``: nothing)."""
    k = kernels.load(dtype)
    outcomes = []
    for name, case in CASES.items():
        arrays = valid(case, dtype)
        case.call(k, arrays)  # the valid call runs
        for arg, what, given in variants(case, arrays, dtype):
            try:
                case.call(k, given)
                outcome = "-"
            except Exception as error:  # noqa: BLE001 (what it was is the answer)
                outcome = f"{type(error).__name__}: {error}"
            outcomes.append({"case": name, "argument": arg, "what": what, "outcome": outcome})
    return outcomes


@pytest.mark.quick
def test_every_exported_array_is_declared_and_has_a_case():
    """Every pointer of every exported C function is an array of ``ARGUMENTS`` (held, per
    call, or made by the wrapper), and every such function has a case here."""
    with_arrays = {name for name, params in kernels.parameters().items()
                   if any(pointer for _, _, pointer, _ in params)}
    assert set(arguments.ARGUMENTS) == with_arrays
    assert {case.function for case in CASES.values()} == with_arrays
    for function, params in kernels.parameters().items():
        if function in with_arrays:
            checks = arguments.checks(kernels.parameters(), torch.float64)[function]
            mine = [a.param for a in (*checks.held, *checks.per_call, *checks.made)]
            assert sorted(mine) == sorted(n for _, n, pointer, _ in params if pointer), function


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=str)
def test_wrong_arguments_raise_and_the_interpreter_survives(dtype):
    code = ("import json, sys, torch, test_kernel_arguments as t; "
            f"print(json.dumps(t.wrong_calls(torch.{str(dtype).split('.')[1]})))")
    tests = str(Path(__file__).parent)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([tests, os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    outcomes = json.loads(done.stdout.splitlines()[-1])
    assert len(outcomes) > 1000
    for o in outcomes:
        function = CASES[o["case"]].function
        assert o["outcome"].startswith(f"ValueError: kernels.{function}: "), o
    # the argument named is the wrong one, or (a size that another array fixed differs) one
    # that says where its sizes came from
    for o in outcomes:
        assert o["argument"] in o["outcome"], o


@pytest.mark.quick
def test_a_view_that_is_only_read_is_copied_and_gives_the_same_numbers(compiled_kernels):
    for case in CASES.values():
        arrays = valid(case, torch.float64)
        plain = {n: None if t is None else t.clone() for n, t in arrays.items()}
        viewed = {n: None if t is None else t.clone() for n, t in arrays.items()}
        read = [a.name for a in declared(case.function, torch.float64)
                if not a.written and arrays[a.name] is not None and arrays[a.name].numel() > 1]
        for name in read:
            t = viewed[name]
            viewed[name] = torch.zeros(*t.shape, 2, dtype=t.dtype)[..., 1].copy_(t)
            assert not viewed[name].is_contiguous()
        assert same(case.call(compiled_kernels, plain),
                    case.call(compiled_kernels, viewed)), case.function
        for name in arrays:
            if plain[name] is not None:
                assert torch.equal(plain[name], viewed[name]), (case.function, name)


@pytest.mark.quick
def test_the_fast_path_gives_what_the_plain_check_gives():
    """A call like the last that passed takes ``fast_path``'s straight-line code: the same
    sizes and addresses as ``check_plain``, and None (the plain check decides) for every wrong
    argument."""
    for case in CASES.values():
        checks = arguments.checks(kernels.parameters(), torch.float64)[case.function]
        arrays = valid(case, torch.float64)
        order = [a.name for a in (*checks.held, *checks.per_call)]
        tensors = tuple(arrays[n] for n in order)
        first = checks.check(tensors, case.flags)
        fast = checks._fast(tensors, case.flags, checks._last)
        assert fast is not None and fast[:2] == first[:2] == checks.check_plain(
            tensors, case.flags)[:2], case
        for _, _, given in variants(case, arrays, torch.float64):
            try:
                assert checks._fast(tuple(given[n] for n in order), case.flags,
                                    checks._last) is None
            except (AttributeError, RuntimeError):  # check gives these to the plain check
                pass


@pytest.mark.quick
def test_the_issues_two_calls_raise_and_say_what_was_expected(compiled_kernels):
    coefficients = torch.rand(2, 7, 5, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"kernels.features: x must be a float64 tensor "
                                         r".*; given a float32 tensor \[2, 2\]"):
        compiled_kernels.features(coefficients, torch.rand(2, 2))
    theta, phi = torch.zeros(2, 4, 16, dtype=torch.float64), torch.zeros(2, 8, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"kernels.act: phi must be a float64 tensor \[R, K\] = "
                                         r"\[2, 16\].*\(K = 16 from theta\); given .*\[2, 8\]"):
        compiled_kernels.act(theta, phi, torch.rand(2, dtype=torch.float64), 1.0)


@pytest.mark.quick
def test_a_size_is_never_a_quotient(compiled_kernels):
    """``x [R, ..., D]`` with as many numbers as ``R`` runs of states but another ``R``:
    refused, not read as other runs' states."""
    coefficients = torch.rand(2, 7, 5, dtype=torch.float64)
    with pytest.raises(ValueError, match="R = 2 from coefficients"):
        compiled_kernels.features(coefficients, torch.rand(4, 3, 2, dtype=torch.float64))
    features = compiled_kernels.features(coefficients, torch.rand(2, 6, 2, dtype=torch.float64))
    assert features.shape == (2, 6, 5)
