"""What a job's learner holds in memory, and whether it fits, said before the job starts.

A Dyna agent's dynamics model holds ``R x A x K x K`` matrices (``K`` NGnet units, ``A``
actions, ``R`` runs): everything else of a job grows as ``R A K`` or less, so past a few
hundred units these matrices are the job's memory. Per run and action, in the config's dtype:

- the learned matrix: ``F_a`` (Simple) or ``dF_a`` (MixFS, MixFS3);
- the transition matrix's caches (``models.base``): ``F_a^T`` always, and ``F_a`` itself where
  it is not the parameter (MixFS; Simple with ``constrain``);
- the autograd rule's optimizer state, one matrix per moment (Adam two, RMSprop one, SGD none);
- copies of the learned ones (the parameter and its optimizer state): the numerical guard
  keeps one. A checkpoint streams the tensors into its file and copies none (writing 106 MB
  of them leaves the process's peak memory as it was), except the last: taken as the last step
  ends and written while the job computes its metrics, it holds a copy of every tensor that is
  not a parameter, the optimizer's moments among them (``hooks.Checkpoint``).

Q(0) learns no model: its learner is ``R A K`` numbers. ``fits`` compares the estimate, plus
``OVERHEAD`` for the interpreter, torch and the rest of the job, with the memory available now
(``available``: the host's, as ``/proc/meminfo`` and the process's cgroup say, or the GPU's),
so a job that would not fit stops before any work, naming the sizes, instead of being killed
an hour in.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: what a job needs beyond its K x K matrices: Python, torch, the task, the records (bytes)
OVERHEAD = 512 * 2**20
#: the optimizer's moments kept per parameter, by ``model.optimizer`` (the autograd rule only)
MOMENTS = {"sgd": 0, "adam": 2, "rmsprop": 1}


@dataclass(frozen=True)
class Footprint:
    """The ``K x K`` matrices of one run and action, by what they are, and their size.

    Attributes:
        matrices: ``{what: how many}`` per run and action.
        n_units: ``K``; ``n_actions``: ``A``; ``itemsize``: bytes per number.
    """

    matrices: dict[str, int]
    n_units: int
    n_actions: int
    itemsize: int

    @property
    def per_matrix(self) -> int:
        return self.n_units**2 * self.itemsize

    @property
    def per_run(self) -> int:
        """Bytes per run: ``A x (the matrices) x K^2 x itemsize``."""
        return self.n_actions * sum(self.matrices.values()) * self.per_matrix

    def total(self, runs: int) -> int:
        return runs * self.per_run

    def words(self) -> str:
        """``3 actions x 4 matrices of 729 x 729 float64 (4.1 MiB each: dF x 1, ...)``."""
        kind = {8: "float64", 4: "float32"}.get(self.itemsize, f"{self.itemsize}-byte")
        parts = ", ".join(f"{name} x {n}" for name, n in self.matrices.items() if n)
        return (f"{self.n_actions} actions x {sum(self.matrices.values())} matrices of "
                f"{self.n_units} x {self.n_units} {kind} ({size_text(self.per_matrix)} each: "
                f"{parts})")


def footprint(model: Any, n_units: int, n_actions: int, itemsize: int = 8) -> Footprint:
    """The matrices a model of config ``model`` (its ``_target_``, ``constrain``,
    ``update_rule``, ``optimizer``; None for Q(0)) holds per run and action at ``K = n_units``.

    A class of one's own counts as its base (a subclass of ``SimpleDynamics`` as Simple,
    anything else as MixFS)."""
    if model is None:
        return Footprint({}, n_units, n_actions, itemsize)
    from hydra.utils import get_class

    from mixfs_torch.models import SimpleDynamics

    get = model.get if hasattr(model, "get") else (lambda k, d=None: getattr(model, k, d))
    simple = issubclass(get_class(str(get("_target_"))), SimpleDynamics)
    learned = "F" if simple else "dF"
    moments = MOMENTS[str(get("optimizer", "sgd"))] if get("update_rule") == "autograd" else 0
    matrices = {learned: 1, "F^T (cache)": 1,
                "F (cache)": 0 if simple and not get("constrain", False) else 1,
                "optimizer moments": moments, "guard's copy": 1 + moments,
                "last checkpoint's copy": moments}
    return Footprint({k: v for k, v in matrices.items() if v}, n_units, n_actions, itemsize)


def available(device: Any = "cpu") -> int | None:
    """The bytes a job may still take: on a GPU, its free memory; on the host, the least of
    ``/proc/meminfo``'s ``MemAvailable`` and what the process's cgroup (v2 or v1) leaves it;
    None where none of these can be read."""
    import torch

    device = torch.device(device)
    if device.type == "cuda":
        return int(torch.cuda.mem_get_info(device)[0])
    found = [b for b in (_meminfo(), _cgroup_room()) if b is not None]
    return min(found) if found else None


def _meminfo(path: Path = Path("/proc/meminfo")) -> int | None:
    try:
        for line in path.read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024  # in kB
    except (OSError, ValueError, IndexError):
        return None
    return None


def _cgroup_room(root: Path = Path("/sys/fs/cgroup")) -> int | None:
    """The cgroup's limit less its usage (v2 ``memory.max``, v1 ``memory.limit_in_bytes``)."""
    for limit, usage in (("memory.max", "memory.current"),
                         ("memory/memory.limit_in_bytes", "memory/memory.usage_in_bytes")):
        try:
            cap = (root / limit).read_text().strip()
            if cap == "max" or int(cap) >= 2**60:  # no limit
                return None
            return max(int(cap) - int((root / usage).read_text().strip()), 0)
        except (OSError, ValueError):
            continue
    return None


def refusal_words(need: Footprint, runs: int, room: int) -> str | None:
    """Why ``runs`` runs of ``need`` do not fit in ``room`` bytes (with ``OVERHEAD``), in words
    that name the sizes and how many runs would fit; None where they fit."""
    total = need.total(runs) + OVERHEAD
    if total <= room:
        return None
    fit = max((room - OVERHEAD) // need.per_run, 0) if need.per_run else runs
    return (f"the job needs about {size_text(total)} and {size_text(room)} is available: "
            f"{runs} runs x {size_text(need.per_run)} per run ({need.words()}), with "
            f"{size_text(OVERHEAD)} for the rest; "
            + (f"at most {fit} runs fit (runs={fit}); or give fewer units "
               "(env.features.n_per_axis) or dtype=float32" if fit else
               "not even one run fits: give fewer units (env.features.n_per_axis) or "
               "dtype=float32"))


def size_text(n: float) -> str:
    """``512 MiB``, ``4.1 GiB``."""
    for unit, size in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            return f"{n / size:.1f} {unit}" if n < 10 * size else f"{n / size:.0f} {unit}"
    return f"{n:.0f} B"
