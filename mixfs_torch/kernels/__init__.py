"""Compiled kernels for a real step on the CPU: the config's ``kernels: compiled`` (the default).

A batched step of the torch code is a few hundred small tensor operations, each costing more in
dispatch than in arithmetic at the sizes of a Dyna job (25 runs of 64 features). Here each part
of the step is one C function that walks the runs one by one: the Q(0) and reward updates, the
models' updates and their transition matrices, the planners' pops and sweeps, the features and
the maze. A run that waits (its episodes done) costs nothing in them.

The torch methods stay the definitions (``kernels: torch`` runs them alone); every function in
``kernels.c`` and ``step.h`` names the method it is the twin of, and the tests hold the two
equal. A twin keeps each update's formula but not torch's order of summation, nor its ``exp``
(its own is within 2 ulp), so the two agree to round-off (1e-12 on every learned tensor after
hundreds of transitions), not bit for bit; the maze's kernel repeats its float64 reference bit
for bit. Where all of ``DynaAgent.learn`` has twins, ``dyna_learn`` runs it as one call.

The library is built on first use with the system's C compiler (``$CC``, else ``cc``), cached
in ``$MIXFS_TORCH_CACHE`` (default ``~/.cache/mixfs_torch``) under a hash of the sources, the
flags and the CPU, and loaded with ``ctypes``: no torch headers, no build step at install. Where
no compiler works, ``load`` says so once and returns None, and the job runs the torch path.

A module that has twins has a ``kernels`` attribute (None: its torch code). ``attach(task,
features, agent, ..., kernels=load(dtype))`` sets it on every part and submodule that takes
them; ``kernels=None`` goes back to torch.

The C functions trust every pointer they are given, so each wrapper checks its tensors first
(``arguments``: dtype, device, shape and contiguity, from the C declarations) and raises
``ValueError`` where one does not fit; no C code runs on it.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import math
import os
import platform
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import torch

from mixfs_torch.kernels import arguments, twins

log = logging.getLogger(__name__)

SOURCES = ("kernels.c", "step.h")
#: tried in turn: the first that builds is used (OpenMP for ``threads > 1``; -march=native for
#: the machine's vector units, 512-bit wide where it has them; -ffp-contract=off: no fused
#: multiply-add the source did not ask for)
_BASE = ("-O3", "-ffp-contract=off", "-fPIC", "-shared")
FLAG_SETS = (
    (*_BASE, "-march=native", "-mprefer-vector-width=512", "-fopenmp"),
    (*_BASE, "-march=native", "-fopenmp"),
    (*_BASE, "-march=native", "-fopenmp-simd"),
    _BASE,
)

_CTYPES = {"i64": ctypes.c_int64, "double": ctypes.c_double, "void": None}
_EXPORT = re.compile(r"EXPORT\s+(\w+)\s+(?:NAME\((\w+)\)|(\w+))\s*\(([^)]*)\)")
_PARAM = re.compile(r"(const\s+)?(\w+)\s*(\*?)\s*(\w+)")

#: the kernels of each dtype, on one thread (None: none could be built)
_loaded: dict[torch.dtype, Kernels | None] = {}
_said: set[str] = set()


def cache_dir() -> Path:
    return Path(os.environ.get("MIXFS_TORCH_CACHE") or Path.home() / ".cache" / "mixfs_torch")


def _cpu() -> str:
    """What the compiled code depends on of this machine (``-march=native``)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
        lines = [line for line in text.splitlines() if line.startswith(("model name", "flags"))]
        return "\n".join(lines[:2])
    except OSError:
        return f"{platform.machine()} {platform.processor()}"


def _say_once(message: str, *args: object, level: int = logging.WARNING) -> None:
    text = message % args
    if text not in _said:
        _said.add(text)
        log.log(level, text)


def build() -> Path | None:
    """The compiled library's path, built now if it is not in the cache; None where no compiler
    builds it (the reason logged once)."""
    here = Path(__file__).parent
    compiler = os.environ.get("CC") or "cc"
    source = b"".join((here / name).read_bytes() for name in SOURCES)
    errors = []
    for flags in FLAG_SETS:
        key = hashlib.sha256(b"\0".join([source, compiler.encode(), " ".join(flags).encode(),
                                         _cpu().encode()])).hexdigest()[:16]
        target = cache_dir() / f"mixfs_kernels-{key}.so"
        if target.is_file():
            return target
        if shutil.which(compiler) is None:
            errors.append(f"no C compiler {compiler!r} (set $CC to one)")
            break
        target.parent.mkdir(parents=True, exist_ok=True)
        # built beside the target under a name of its own and renamed into place (one atomic
        # step): jobs of a sweep that start together each build their own, and none loads a
        # half-written file; the partial file goes whatever happens to the build
        fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}-", suffix=".part", dir=target.parent)
        os.close(fd)
        cmd = [compiler, *flags, "-o", tmp, str(here / "kernels.c"), "-lm"]
        built = False
        try:
            done = subprocess.run(cmd, capture_output=True, text=True)
            if done.returncode == 0:
                os.replace(tmp, target)
                built = True
        finally:
            if not built:  # (a compiler that failed may have removed it already)
                Path(tmp).unlink(missing_ok=True)
        if built:
            log.debug("built %s: %s", target, " ".join(cmd))
            return target
        errors.append(f"{' '.join(cmd)}: {done.stderr.strip().splitlines()[-1:]}")
    _say_once("the compiled kernels could not be built (%s): the job runs the torch path "
              "(kernels=torch), which gives the same results to within rounding, more slowly",
              "; ".join(errors))
    return None


def load(dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu",
         threads: int | None = 1) -> Kernels | None:
    """The kernels for ``dtype`` (float64 or float32) on ``device``, or None where there are
    none: on a GPU (they are CPU code; said once), or where no compiler builds them (said once).
    ``threads`` > 1 splits the runs of the larger kernels over that many threads; None is 1,
    whatever an earlier call asked for (each count is an object of its own)."""
    if torch.device(device).type != "cpu":
        _say_once("the compiled kernels are CPU code: on %s the job runs the torch path",
                  torch.device(device).type, level=logging.INFO)
        return None
    if dtype not in (torch.float64, torch.float32):
        raise ValueError(f"the kernels are for float64 and float32, not {dtype}")
    if dtype not in _loaded:
        path = build()
        _loaded[dtype] = None if path is None else Kernels(ctypes.CDLL(str(path)), dtype)
    kernels = _loaded[dtype]
    return None if kernels is None else kernels.with_threads(1 if threads is None else threads)


def attach(*parts: object, kernels: Kernels | None) -> None:
    """Give ``kernels`` to every part that may step with them: each object in ``parts`` and,
    for a module, each of its submodules with a ``kernels`` attribute (the features, Q, the
    models, the planners; a task such as the maze). A part whose class, methods or settings are
    not exactly those its twin was written against (``twins.refusal``: a subclass, an edited or
    replaced method, a setting the twin does not honour) keeps the torch path, and the reason
    is logged once. ``kernels=None``: torch everywhere."""
    for part in parts:
        for sub in part.modules() if isinstance(part, torch.nn.Module) else [part]:
            if not hasattr(sub, "kernels"):
                continue
            reason = None if kernels is None else twins.refusal(sub)
            if kernels is not None and reason is None and isinstance(sub, torch.nn.Module):
                dtypes = {t.dtype for t in [*sub.parameters(recurse=False),
                                            *sub.buffers(recurse=False)] if t.is_floating_point()}
                if dtypes - {kernels.dtype}:
                    raise ValueError(f"{kernels} cannot step {type(sub).__name__}, whose "
                                     f"tensors are {sorted(map(str, dtypes))}")
            if reason is not None:
                _say_once("%s steps on the torch path: %s", type(sub).__name__, reason,
                          level=logging.INFO)
            sub.kernels = kernels if reason is None else None


def paths(task: object, features: object, agent: object) -> dict[str, str | None]:
    """Which path each part of a job steps on, ``compiled`` or ``torch`` (None: the job has no
    such part, as Q(0) has no model), as ``metrics.json``'s ``agent.kernels`` says it:
    ``features``, ``q``, ``reward``, ``model``, ``planner``, ``task``, and ``learn``, which is
    ``compiled`` where the whole learning step is the one fused call (``DynaAgent.fused``)."""
    found = {name: None if part is None else _path_of(part)
             for name, part in _parts(task, features, agent).items()}
    found["learn"] = "compiled" if agent.fused() else "torch"
    return found


def _parts(task: object, features: object, agent: object) -> dict[str, object | None]:
    """A job's parts by name, in the order the start line names them (None: the job has none,
    as Q(0) has no model)."""
    plans = agent.plans
    return {"features": features, "q": agent.q, "reward": agent.reward if plans else None,
            "model": agent.model if plans else None,
            "planner": agent.planner if plans else None, "task": task}


def _path_of(part: object) -> str:
    return "torch" if getattr(part, "kernels", None) is None else "compiled"


def describe(task: object, features: object, agent: object, asked: bool) -> str:
    """The parts and their paths in words, for the job's start line: ``compiled for NGnet,
    LinearQ, RewardModel, MixFS, DynaMG (the learn fused); torch for BatchedGym (BatchedGym
    has no compiled twin)``. ``asked``: whether the job asked for the compiled kernels."""
    parts = [part for part in _parts(task, features, agent).values() if part is not None]
    if not asked:
        return "torch for every part (kernels=torch)"
    if all(_path_of(p) == "torch" for p in parts if twins.refusal(p) is None):
        if any(twins.refusal(p) is None for p in parts):
            return "torch for every part (no compiled kernels on this machine: see above)"
    compiled = [type(p).__name__ for p in parts if _path_of(p) == "compiled"]
    torch_parts = [f"{type(p).__name__} ({twins.refusal(p) or 'sent back to torch'})"
                   for p in parts if _path_of(p) == "torch"]
    words = []
    if compiled:
        fused = " (the learn fused)" if agent.fused() else ""
        words.append(f"compiled for {', '.join(compiled)}{fused}")
    if torch_parts:
        words.append(f"torch for {', '.join(torch_parts)}")
    return "; ".join(words)


def signatures() -> dict[str, tuple[str, list[str], bool]]:
    """Every exported C function, ``name -> (result, [argument types], templated)``, read from
    the sources' ``EXPORT`` declarations: ``i64``, ``double``, or a pointer (``"p"``);
    ``templated``: one function per floating type (``NAME(f)``, ``f_f64`` and ``f_f32``)."""
    return {name: (result, ["p" if pointer else ctype for ctype, _, pointer, _ in params],
                   templated)
            for name, (result, params, templated) in _declarations().items()}


def parameters() -> dict[str, list[tuple[str, str, bool, bool]]]:
    """Every exported C function's parameters, ``name -> [(C type, name, pointer, const)]``
    (``REAL``: the kernels' float type), from the same declarations."""
    return {name: params for name, (_, params, _) in _declarations().items()}


def _declarations() -> dict[str, tuple[str, list[tuple[str, str, bool, bool]], bool]]:
    here, found = Path(__file__).parent, {}
    for source in SOURCES:
        for result, templated, plain, args in _EXPORT.findall((here / source).read_text()):
            params = []
            for arg in args.split(","):
                const, ctype, star, name = _PARAM.fullmatch(arg.strip()).groups()
                params.append((ctype, name, bool(star), bool(const)))
            found[templated or plain] = (result, params, bool(templated))
    return found


def _bind(lib: ctypes.CDLL, name: str, result: str, types: list[str]):
    fn = getattr(lib, name)
    fn.argtypes = [ctypes.c_void_p if t == "p" else _CTYPES[t] for t in types]
    fn.restype = _CTYPES[result]
    return fn


class Kernels:
    """The compiled functions for one dtype and thread count, each taking torch tensors.

    The methods mirror the torch methods they replace and write into the same tensors (a
    module's parameters and buffers), so a job can switch between the two at any step. Each
    checks its tensors before its C function runs (``arguments``: dtype, device, shape,
    contiguity) and raises ``ValueError`` where one does not fit. ``threads`` is fixed: another
    count is another object (``with_threads``), which shares the library.
    """

    def __init__(self, lib: ctypes.CDLL, dtype: torch.dtype) -> None:
        self.dtype, self._threads = dtype, 1
        suffix = "_f64" if dtype is torch.float64 else "_f32"
        names = signatures()
        self._fn = {name: _bind(lib, name + suffix if templated else name, result, types)
                    for name, (result, types, templated) in names.items()
                    if name != "exp_below_zero_f64"}
        self._params = parameters()
        self._checks = arguments.checks(self._params, dtype)
        self._siblings = {1: self}
        tiny = torch.finfo(dtype).tiny
        #: NGnet's floor under the largest log-density, and its exp (features.NGnet.forward)
        self.floor = math.log(tiny) + 8.0
        self.exp_floor = math.exp(self.floor)

    @property
    def threads(self) -> int:
        """The threads between which the larger kernels split the runs."""
        return self._threads

    def with_threads(self, threads: int) -> Kernels:
        """These kernels with ``threads`` threads: one object per count, sharing the library
        (each with checks of its own)."""
        threads = int(threads)
        if threads < 1:
            raise ValueError(f"the kernels' threads must be at least 1, not {threads}")
        if threads not in self._siblings:
            other = object.__new__(Kernels)  # not copy.copy: that would load (__reduce__)
            other.__dict__.update(self.__dict__, _threads=threads,
                                  _checks=arguments.checks(self._params, self.dtype))
            self._siblings[threads] = other
        return self._siblings[threads]

    def __repr__(self) -> str:
        return f"Kernels({self.dtype}, threads={self.threads})"

    def __reduce__(self):
        return load, (self.dtype, "cpu", self.threads)  # a copy loads the same library

    # --- features --------------------------------------------------------------------------

    def features(self, coefficients: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """``NGnet.forward(x)``: ``coefficients [R, M, K]``, ``x [R, ..., D]`` ->
        ``[R, ..., K]``."""
        s, (coef, xp), _copies = self._checks["features"].check((coefficients, x))
        out = torch.empty(*x.shape[:-1], s["K"], dtype=self.dtype)
        self._fn["features"](s["R"], s["N"], s["D"], s["K"], coef, xp, out.data_ptr(),
                             self.floor, self.exp_floor, self.threads)
        return out

    # --- Q(0) and the reward model ---------------------------------------------------------

    def act(self, theta: torch.Tensor, phi: torch.Tensor, u: torch.Tensor,
            tau: float) -> torch.Tensor:
        s, p, _copies = self._checks["act"].check((theta, phi, u))
        action = torch.empty(s["R"], dtype=torch.long)
        self._fn["act"](s["R"], s["A"], s["K"], *p, tau, action.data_ptr())
        return action

    def q_update(self, theta, phi, action, reward, phi_next, active, alpha, gamma):
        s, p, _copies = self._checks["q_update"].check(
            (theta, phi, action, reward, phi_next, active))
        delta = torch.empty(s["R"], dtype=self.dtype)
        self._fn["q_update"](s["R"], s["A"], s["K"], *p, alpha, gamma, delta.data_ptr())
        return delta

    def reward_update(self, b, phi, action, reward, active, alpha) -> None:
        s, p, _copies = self._checks["reward_update"].check((b, phi, action, reward, active))
        self._fn["reward_update"](s["R"], s["A"], s["K"], *p, alpha)

    # --- the dynamics models ---------------------------------------------------------------

    def simple_update(self, F, F_t, phi, action, phi_next, active, alpha, stale):
        s, p, _copies = self._checks["simple_update"].check(
            (F, F_t, stale, phi, action, phi_next, active))
        F, F_t, stale, phi, action, phi_next, active = p
        feature_sq = torch.empty(s["R"], dtype=self.dtype)
        self._fn["simple_update"](s["R"], s["A"], s["K"], F, F_t, phi, action, phi_next, active,
                                  alpha, stale, feature_sq.data_ptr(), self.threads)
        return feature_sq

    def mixfs_update(self, dF, W, d, A, a_rate, coefficients, x, phi, action, x_next, phi_next,
                     active, alpha, stale):
        s, p, _copies = self._checks["mixfs_update"].check(
            (dF, W, d, A, coefficients, stale, x, phi, action, x_next, phi_next, active))
        dF, W, d, A, coef, stale, x, phi, action, x_next, phi_next, active = p
        feature_sq = torch.empty(s["R"], dtype=self.dtype)
        state = torch.empty(s["R"], dtype=self.dtype)
        self._fn["mixfs_update"](s["R"], s["A"], s["K"], s["D"], dF, W, d, A, a_rate, coef, x,
                                 phi, action, x_next, phi_next, active, alpha, stale,
                                 feature_sq.data_ptr(), state.data_ptr(), self.floor,
                                 self.exp_floor, self.threads)
        return feature_sq, state

    def mixfs_refresh(self, dF, W, d, A, centres, coefficients, stale, recomputed, constrain,
                      matrix_t, behind, partial, ok) -> None:
        """The stale pairs' ``matrix_t`` refreshed (and counted), and the rows of the partial
        pairs that the fused learn left out (not ``ok``) computed."""
        s, p, _copies = self._checks["mixfs_refresh"].check(
            (dF, W, d, A, centres, coefficients, stale, recomputed, matrix_t, behind, partial, ok))
        dF, W, d, A, centres, coef, stale, recomputed, matrix_t, behind, partial, ok = p
        self._fn["mixfs_refresh"](s["R"], s["A"], s["K"], s["D"], dF, W, d, A, centres, coef,
                                  stale, recomputed, int(constrain), matrix_t, behind, partial,
                                  ok, self.floor, self.exp_floor, self.threads)

    def simple_refresh(self, F, stale, mirrored, recomputed, constrain, matrix,
                       matrix_t) -> None:
        s, p, _copies = self._checks["simple_refresh"].check(
            (F, stale, mirrored, recomputed, matrix, matrix_t), _CONSTRAIN if constrain else ())
        self._fn["simple_refresh"](s["R"], s["A"], s["K"], *p[:4], int(constrain), *p[4:])

    # --- planning --------------------------------------------------------------------------

    def put_features(self, queue, phi, delta, active, th1) -> None:
        s, p, _copies = self._checks["put_features"].check((queue, phi, delta, active))
        self._fn["put_features"](s["R"], s["K"], *p, th1)

    def any_queued(self, queue: torch.Tensor, active: torch.Tensor) -> bool:
        s, p, _copies = self._checks["any_queued"].check((queue, active))
        return bool(self._fn["any_queued"](s["R"], s["K"], *p))

    def plan(self, theta, F, F_t, b, queue, active, updates, n_plan, th2, gamma, alpha,
             pops=None) -> None:
        """``DynaMG.plan`` in the sequential order; ``F`` may be None (read from ``F_t``);
        ``pops [R]`` (long), where given, counts each run's pops."""
        s, p, _copies = self._checks["plan"].check((theta, F, F_t, b, queue, updates, pops, active))
        theta, F, F_t, b, queue, updates, pops, active = p
        self._fn["plan"](s["R"], s["A"], s["K"], theta, F, F_t, b, queue, active, updates, pops,
                         n_plan, th2, gamma, alpha, self.threads)

    def random_backups(self, theta, F_t, b, j, active, updates, gamma, alpha) -> None:
        s, p, _copies = self._checks["random_backups"].check((theta, F_t, b, updates, j, active))
        theta, F_t, b, updates, j, active = p
        self._fn["random_backups"](s["R"], s["A"], s["K"], theta, F_t, b, j, s["n"], active,
                                   updates, gamma, alpha)

    # --- the agent's learning step, fused ----------------------------------------------------

    def dyna_learn(self, tr, q, reward, model, planner, sums) -> torch.Tensor:
        """``DynaAgent.learn`` in one call (``DynaAgent._learn_fused`` gives the parts):
        returns the TD errors ``[R]``. ``model["kind"]``: 0 for Simple, 1 for MixFS."""
        theta, q_alpha, q_gamma = q
        b, r_alpha = reward
        queue, updates, n_plan, th1, th2, p_gamma, p_alpha = planner
        m, kind, constrain = model, model["kind"], bool(model["constrain"])
        flags = _MODEL_FLAGS.get((kind, constrain))
        if flags is None:
            raise ValueError(f'kernels.dyna_learn: model["kind"] must be 0 (Simple) or 1 '
                             f"(MixFS); given {kind!r}")
        s, p, _copies = self._checks["dyna_learn"].check((
            theta, b, m["F"], m.get("W"), m.get("d"), m.get("A"), m.get("coefficients"),
            m.get("centres"), m["stale"], m.get("mirrored"), m["recomputed"], m.get("matrix"),
            m["matrix_t"], m["behind"], *m.get("rows", _NO_ROWS), queue, updates, *sums,
            tr.x, tr.phi, tr.action, tr.reward, tr.x_next, tr.phi_next, tr.active), flags)
        (theta, b, F, W, d, A, coef, centres, stale, mirrored, recomputed, matrix, matrix_t,
         behind, partial, ok, guess, mono, top, queue, updates, *sums,
         x, phi, action, rew, x_next, phi_next, active) = p
        r = s["R"]
        delta = torch.empty(r, dtype=self.dtype)
        feature_sq, state = torch.empty(r, dtype=self.dtype), torch.empty(r, dtype=self.dtype)
        self._fn["dyna_learn"](
            r, s["A"], s["K"], s["D"], x, phi, action, rew, x_next, phi_next, active, theta,
            q_alpha, q_gamma, delta.data_ptr(), b, r_alpha, kind, int(constrain), m["alpha"], F,
            W, d, A, m.get("a_rate", 0.0), coef, centres, stale, mirrored, recomputed, matrix,
            matrix_t, behind, partial, ok, guess, mono, top, queue, updates, n_plan, th1, th2,
            p_gamma, p_alpha, feature_sq.data_ptr(), state.data_ptr(), *sums, self.floor,
            self.exp_floor, self.threads)
        return delta

    # --- the episodes' records -----------------------------------------------------------

    def record(self, reward, terminated, truncated, active, dropped, episode, episode_return,
               episode_length, returns, lengths, terminations, real_steps, phi_next=None,
               phi_start=None):
        """``Rollout.step``'s bookkeeping after a real step (``active`` is updated in place, and
        ``phi_next``, where given, takes ``phi_start``'s rows where an episode ended): returns
        ``done [R]``, the number of episodes that ended and the fewest episodes a run not
        dropped has finished."""
        s, p, _copies = self._checks["record"].check((
            active, dropped, episode, episode_return, episode_length, returns, lengths,
            terminations, real_steps, phi_start, reward, terminated, truncated, phi_next),
            () if phi_next is None else _RESTARTS)
        (active, dropped, episode, episode_return, episode_length, returns, lengths,
         terminations, real_steps, phi_start, reward, terminated, truncated, phi_next) = p
        r = s["R"]
        done = torch.empty(r, dtype=torch.bool)
        slowest = torch.empty((), dtype=torch.long)
        k = 0 if phi_next is None else s["K"]
        ended = self._fn["record"](r, s["E"], k, reward, terminated, truncated, active, dropped,
                                   episode, episode_return, episode_length, returns, lengths,
                                   terminations, real_steps, done.data_ptr(), phi_next,
                                   phi_start, slowest.data_ptr())
        return done, ended, int(slowest)

    # --- the maze --------------------------------------------------------------------------

    def maze_step(self, position, t, action, active, walls, task, n_substeps, max_steps):
        """``BatchedMaze2D.step`` in float64: returns the new ``position``, ``reward``,
        ``terminated`` and ``truncated``; ``t`` advances in place."""
        s, p, _copies = self._checks["maze_step"].check((walls, task, t, position, action, active))
        walls, task, t, position, action, active = p
        r = s["R"]
        moved = torch.empty(r, 2, dtype=torch.float64)
        reward = torch.empty(r, dtype=torch.float64)
        terminated = torch.empty(r, dtype=torch.bool)
        truncated = torch.empty(r, dtype=torch.bool)
        self._fn["maze_step"](r, position, moved.data_ptr(), t, action, active, walls, s["W"],
                              task, n_substeps, max_steps, reward.data_ptr(),
                              terminated.data_ptr(), truncated.data_ptr())
        return moved, reward, terminated, truncated


#: the flags of ``arguments.ARGUMENTS``' conditions that the wrappers raise
_CONSTRAIN, _RESTARTS = ("constrain",), ("phi_next",)
_MODEL_FLAGS = {(0, False): ("simple",), (0, True): ("simple", "constrain"),
                (1, False): ("mixfs",), (1, True): ("mixfs", "constrain")}
_NO_ROWS = (None,) * 5
