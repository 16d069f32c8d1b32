"""Loading finished Hydra multiruns for the figure scripts, and what the figures share.

A sweep directory holds one job directory per sweep point, at any depth (``<dir>/model=simple/
seed=0``, or numbered ``<dir>/0``), each with the ``metrics.json`` its experiment wrote. Two
kinds of job exist:

- accuracy (Fig. 2): ``label``, ``n_samples [N]``, ``rms_runs [R][N]``;
- navigation (Figs. 4, 5): ``label``, ``returns [R][E]``, ``maze``, and ``final_state.pt`` beside
  it.

Jobs with the same label are one agent whose runs were split over several jobs: their runs are
concatenated (a batched job of ``R`` runs equals ``R`` one-run jobs, see ``mixfs_torch.seeding``).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

ACCURACY = "accuracy"
NAVIGATION = "navigation"
_SCRIPT = {ACCURACY: "tools/plot_fig2.py", NAVIGATION: "tools/plot_navigation.py"}

DPI = 150


class RunsError(ValueError):
    """A multirun that the scripts cannot plot; the message says which file and why."""


@dataclass
class Job:
    """One job directory's ``metrics.json``."""

    path: Path
    metrics: dict

    @property
    def label(self) -> str:
        return str(self.metrics["label"])

    @property
    def config(self) -> dict:
        return self.metrics.get("config") or {}

    @property
    def kind(self) -> str:
        if "rms_runs" in self.metrics:
            return ACCURACY
        if "returns" in self.metrics:
            return NAVIGATION
        raise RunsError(f"{self.path / 'metrics.json'}: neither 'rms_runs' (an accuracy job) nor "
                        "'returns' (a navigation job) is in it")


@dataclass
class Agent:
    """The jobs of one label, their runs stacked along axis 0."""

    label: str
    jobs: list[Job] = field(default_factory=list)

    def stack(self, key: str) -> np.ndarray:
        """``metrics[key]`` of every job, ``[R_job, T]`` each, concatenated to ``[R, T]``."""
        parts = []
        for job in self.jobs:
            try:
                part = np.asarray(job.metrics[key], dtype=np.float64)
            except KeyError:
                raise RunsError(f"{job.path / 'metrics.json'}: no '{key}'") from None
            except ValueError:
                raise RunsError(f"{job.path / 'metrics.json'}: '{key}' is ragged; every run needs "
                                "the same number of entries") from None
            if part.ndim != 2 or part.shape[0] == 0:
                raise RunsError(f"{job.path / 'metrics.json'}: '{key}' must be a non-empty list "
                                f"of runs, each a list, got shape {part.shape}")
            parts.append(part)
        if len({p.shape[1] for p in parts}) > 1:
            raise RunsError(f"{self.label}: the jobs disagree on the length of '{key}': "
                            + ", ".join(f"{j.path} has {p.shape[1]}"
                                        for j, p in zip(self.jobs, parts, strict=True)))
        return np.concatenate(parts, axis=0)


def _job_dirs(root: Path) -> list[Path]:
    """The job directories under ``root`` (``root`` itself if it is one), in job order.

    A sweep folder holds one folder per setting and in it one per seed
    (``model=simple/seed=0``), or plain numbered job folders: every folder below ``root`` that
    holds a ``metrics.json`` is a job, at any depth. A leaf folder without one (a job that did
    not finish) is skipped with a warning.
    """
    if not root.is_dir():
        raise RunsError(f"{root}: not a directory")
    if (root / "metrics.json").is_file():
        return [root]

    def order(p: Path) -> tuple:
        return tuple((not part.isdigit(), int(part) if part.isdigit() else 0, part)
                     for part in p.relative_to(root).parts)

    found, unfinished = [], []
    for sub in sorted((p for p in root.rglob("*") if p.is_dir()), key=order):
        if any(part.startswith(".") for part in sub.relative_to(root).parts):
            continue
        if (sub / "metrics.json").is_file():
            found.append(sub)
        elif not any(c.is_dir() and not c.name.startswith(".") for c in sub.iterdir()):
            unfinished.append(sub)
    for sub in unfinished:
        log.warning("%s: no metrics.json, skipped (unfinished or failed job?)", sub)
    if not found:
        raise RunsError(f"{root}: no metrics.json in it or in any of its subdirectories; "
                        "is this a finished Hydra multirun directory?")
    return found


def load_jobs(roots: list[str | Path], kind: str) -> list[Job]:
    """Every job under the multirun directories ``roots``; all of them must be of ``kind``."""
    jobs, seen = [], set()
    for root in roots:
        for path in _job_dirs(Path(root)):
            if path.resolve() in seen:
                log.warning("%s: given twice, read once", path)
                continue
            seen.add(path.resolve())
            try:
                metrics = json.loads((path / "metrics.json").read_text())
            except json.JSONDecodeError as e:
                raise RunsError(f"{path / 'metrics.json'}: not valid JSON ({e})") from None
            if not isinstance(metrics, dict) or "label" not in metrics:
                raise RunsError(f"{path / 'metrics.json'}: no 'label'")
            jobs.append(Job(path, metrics))
    kinds = {job.kind for job in jobs}
    if len(kinds) > 1:
        per_kind = {k: [str(j.path) for j in jobs if j.kind == k] for k in sorted(kinds)}
        raise RunsError("accuracy and navigation jobs are mixed: "
                        + "; ".join(f"{k}: {', '.join(p)}" for k, p in per_kind.items()))
    (found,) = kinds
    if found != kind:
        raise RunsError(f"these are {found} jobs ({jobs[0].path}, ...); plot them with "
                        f"{_SCRIPT[found]}")
    return jobs


def _plans(job: Job) -> bool:
    """Whether the job's agent plans; Q(0) has no reward model for reward sources to change."""
    planner = job.config.get("planner")
    if isinstance(planner, dict) and "_target_" in planner:
        return planner["_target_"] is not None
    return job.label != "Q(0)"


def _uses_reward_sources(job: Job) -> bool:
    return bool(job.config.get("reward_sources", False)) and _plans(job)


def _run_ids(job: Job) -> set[tuple] | None:
    """``(seed, run)`` of every run the job holds, where its config says (mixfs_torch.seeding)."""
    c = job.config
    if not all(isinstance(c.get(k), int) for k in ("seed", "first_run", "runs")):
        return None
    return {(c["seed"], c["first_run"] + r) for r in range(c["runs"])}


def group_agents(jobs: list[Job]) -> list[Agent]:
    """The jobs grouped by label, in the order of ``label_order``.

    Where some jobs use reward sources and others do not (Fig. 4 and Fig. 5 directories plotted
    together), the planning agents with reward sources become agents of their own,
    ``"<label> + reward sources"``, instead of being pooled with the others. A job whose runs
    (seed and run index) another job of the same agent already holds is left out, so that the
    Q(0) job of Fig. 5, the same agent as Fig. 4's, is not counted twice.
    """
    mixed = len({_uses_reward_sources(j) for j in jobs}) > 1
    agents: dict[str, Agent] = {}
    for job in jobs:
        name = f"{job.label} + reward sources" if mixed and _uses_reward_sources(job) else job.label
        agent = agents.setdefault(name, Agent(name))
        ids = _run_ids(job)
        if ids is not None and any(ids & (_run_ids(j) or set()) for j in agent.jobs):
            log.warning("%s: %s holds runs (same seed and run index) that another job of this "
                        "agent holds; left out", name, job.path)
            continue
        agent.jobs.append(job)
    for agent in agents.values():
        if len(agent.jobs) > 1:
            log.info("%s: runs of %d jobs pooled (%s)", agent.label, len(agent.jobs),
                     ", ".join(str(j.path) for j in agent.jobs))
            differ = _config_differences([j.config for j in agent.jobs])
            if differ:
                log.warning("%s: the pooled jobs' configs differ in %s; give them different "
                            "labels if they are different agents", agent.label, ", ".join(differ))
    return sorted(agents.values(), key=lambda a: label_order(a.label))


# keys in which the jobs of one agent may differ: they say which runs a job holds and how it
# ran, not what the agent is
_RUN_KEYS = {"seed", "first_run", "runs", "device", "dtype", "hydra", "tensorboard",
             "per_run_curves", "log_every"}


def _flatten(config: dict, prefix: str = "") -> dict:
    flat = {}
    for key, value in config.items():
        if key in _RUN_KEYS:
            continue
        if isinstance(value, dict):
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _config_differences(configs: list[dict]) -> list[str]:
    """The dotted keys whose values are not the same in all ``configs``."""
    flat = [_flatten(c) for c in configs]
    keys = sorted(set().union(*flat))
    return [k for k in keys if any(f.get(k, "<unset>") != flat[0].get(k, "<unset>") for f in flat)]


# Colours are fixed per model so that an agent looks the same in every figure.
_FAMILIES = [  # (what the label contains, colour); the first match wins
    ("autograd", "tab:purple"),
    ("MixFS", "tab:red"),
    ("Simple", "tab:blue"),
    ("Q(0)", "0.45"),
]
_OTHER_COLOURS = ["tab:green", "tab:orange", "tab:brown", "tab:pink", "tab:olive", "tab:cyan"]
_ORDER = ["Q(0)", "Simple", "MixFS", "autograd"]


def _family(label: str) -> int | None:
    for i, (key, _) in enumerate(_FAMILIES):
        if key in label:
            return i
    return None


def label_order(label: str) -> tuple:
    """Q(0), Simple, MixFS, MixFS (autograd), then anything else by name."""
    fam = _family(label)
    rank = _ORDER.index(_FAMILIES[fam][0]) if fam is not None else len(_ORDER)
    return (rank, "reward sources" in label, label)


def agent_style(label: str) -> dict:
    """Line colour and style for an agent: the model fixes the colour, reward sources dash it."""
    fam = _family(label)
    if fam is not None:
        colour = _FAMILIES[fam][1]
    else:  # a label the project does not know: a stable colour from its name
        colour = _OTHER_COLOURS[sum(map(ord, label)) % len(_OTHER_COLOURS)]
    return {"color": colour, "linestyle": "--" if "reward sources" in label else "-"}


def mean_ci(values: np.ndarray, level: float = 0.95) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over runs and its percentile-bootstrap interval: ``[R, ...] -> 3 x [...]``."""
    from mixfs_torch.stats import bootstrap_ci

    values = np.asarray(values, dtype=np.float64)
    lo, hi = bootstrap_ci(values, level=level)
    return values.mean(axis=0), np.asarray(lo), np.asarray(hi)


def mean_interval(mean: float, lo: float, hi: float, fmt: str = "{:.4f}") -> str:
    """``mean [lo, hi]``, the way the tables write a mean and its interval."""
    return f"{fmt.format(mean)} [{fmt.format(lo)}, {fmt.format(hi)}]"


def markdown_table(header: list[str], rows: list[list[str]], right: set[int] = frozenset()) -> str:
    """A Markdown table; columns whose index is in ``right`` are right-aligned."""
    widths = [max(len(str(c)) for c in col) for col in zip(header, *rows, strict=True)]

    def line(cells):
        return "| " + " | ".join(str(c).rjust(w) if i in right else str(c).ljust(w)
                                 for i, (c, w) in enumerate(zip(cells, widths, strict=True))) + " |"
    rule = "| " + " | ".join("-" * (w - 1) + ":" if i in right else "-" * w
                             for i, w in enumerate(widths)) + " |"
    return "\n".join([line(header), rule, *(line(r) for r in rows)])


def setup_logging() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s: %(message)s")


def use_agg() -> None:
    """Render to files only, whatever backend the environment asks for."""
    import matplotlib

    matplotlib.use("Agg", force=True)


def plain_log_ticks(axis) -> None:
    """Tick labels of a log axis as plain numbers (0.05, 100); on a range of at most 1.5 decades
    the minor ticks at 2, 3 and 5 times a power of ten are labelled too."""
    from matplotlib.ticker import FuncFormatter, NullFormatter

    def minor(v, _):
        mantissa = v / 10 ** np.floor(np.log10(v) + 1e-9)
        return f"{v:g}" if round(mantissa) in (2, 3, 5) else ""

    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    lo, hi = axis.get_view_interval()
    short = lo > 0 and np.log10(hi / lo) <= 1.5
    axis.set_minor_formatter(FuncFormatter(minor) if short else NullFormatter())
