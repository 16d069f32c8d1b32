"""Learning to control a task, every run at once: Figs. 4 and 5, and any task after them.

``build(cfg, device, dtype) -> Setup`` makes every run's task, features and agent, the only
place that reads their config (a new task is a new builder or ``env`` config, never a change to
the loop); ``Rollout`` holds them between two batched steps, ``step()`` being one real step of
every active run; ``Loop`` is the job, a short loop over batched steps that calls the hooks
(``experiments.hooks``). A run whose episode ends starts its next one on the following step, so
no run waits for the slowest; a run done with its ``cfg.episodes`` waits, masked.
"""

from __future__ import annotations

import dataclasses
import gc
import logging
import pickle
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf, open_dict

from mixfs_torch import kernels, memory
from mixfs_torch.agent import DynaAgent, LinearQ
from mixfs_torch.app import Job, read_metrics, without_resume
from mixfs_torch.choices import KernelPath, ResumeCode
from mixfs_torch.config import (
    ConfigError,
    keys,
    overridden,
    refusal,
    runtime,
    scalar,
    validate,
)
from mixfs_torch.experiments import hooks as H
from mixfs_torch.experiments.images import ValueImage
from mixfs_torch.experiments.model_error import MatrixError, ModelState, model_state
from mixfs_torch.features import NGnet
from mixfs_torch.identity import code, label, short
from mixfs_torch.kernels.twins import has_twin
from mixfs_torch.logging import Writer, load_checkpoint
from mixfs_torch.models import RewardModel, Transition
from mixfs_torch.models.matrix_error import (
    cannot_step_from,
    column_errors,
    summaries,
    true_columns,
)
from mixfs_torch.models.matrix_error import matrix_errors as errors_on_task
from mixfs_torch.preflight import json_key as preflight_key
from mixfs_torch.provenance import KEY as PROVENANCE
from mixfs_torch.provenance import Provenance
from mixfs_torch.provenance import table as provenance_table
from mixfs_torch.seeding import RunStreams, run_generators
from mixfs_torch.stats import bootstrap_ci

log = logging.getLogger(__name__)

BASIS_STREAM, ACTION_STREAM = 0, 1  # the streams of each run (mixfs_torch.seeding)


@dataclass
class Setup:
    """What a builder makes: the task (the batched task protocol: ``n_actions``, ``low`` and
    ``high``, ``reset(done)``, ``step(action, active)``, ``settings()``, ``state_dict``), the
    features and the agent, all with the run dimension first."""

    task: Any
    features: NGnet
    agent: DynaAgent


Builder = Callable[[DictConfig, torch.device, torch.dtype], Setup]


def build(cfg: DictConfig, device: torch.device, dtype: torch.dtype) -> Setup:
    """The task of ``cfg.env`` (the batched task protocol, ``envs.base``), an NGnet grid over
    its box and the agent; an argument a component refuses is refused as its config key."""
    runs = cfg.runs
    task, features = task_and_features(cfg, runs, device, dtype)
    n_actions, n_units = task.n_actions, features.n_units
    plans = _plans(cfg)
    fits_in_memory(cfg, n_units, n_actions, cfg.model if plans else None, dtype, device)
    with keys():
        q = LinearQ(runs, n_actions, n_units, cfg.alpha, cfg.gamma, cfg.tau, dtype, device)
    model = reward = planner = None
    if plans:  # else Q(0): no model to learn
        with keys("model."):
            model = instantiate(cfg.model, features=features, n_actions=n_actions)
        with keys():
            reward = RewardModel(features, n_actions, cfg.alpha)
        with keys("planner."):
            planner = instantiate(cfg.planner, runs=runs, n_units=n_units, dtype=dtype,
                                  device=device)
        if cfg.reward_sources:
            index, priority = reward_sources(cfg, reward)
            if priority is not None:
                planner.put(index, priority)
    return Setup(task, features, DynaAgent(q, model, reward, planner))


def _plans(cfg: DictConfig) -> bool:
    """Whether the job's agent plans (a planner with ``n_plan > 0``), and so learns a model;
    else it is Q(0)."""
    return bool(cfg.planner.get("_target_") and cfg.planner.n_plan > 0)


def task_and_features(cfg: DictConfig, runs: int, device: torch.device,
                      dtype: torch.dtype) -> tuple[Any, NGnet]:
    """The task of ``cfg.env`` and the NGnet grid over its box, for ``runs`` runs; a value
    either refuses is refused as its config key (``env.*``, ``env.features.*``)."""
    task_cfg = OmegaConf.to_container(cfg.env, resolve=True)
    grid = task_cfg.pop("features")
    with keys("env."):
        # a task draws its own randomness from the runs' TASK_STREAM (envs.base)
        task = instantiate(task_cfg, runs=runs, seed=cfg.seed, first_run=cfg.first_run,
                           dtype=dtype, device=device, _convert_="all")
    with keys("env.features."):
        features = NGnet.grid(runs, grid["n_per_axis"], low=task.low.tolist(),
                              high=task.high.tolist(), std_scale=grid["std_scale"],
                              noise=grid["noise"], max_units=grid["max_units"], dtype=dtype,
                              device=device, generators=run_generators(cfg.seed, runs,
                                                                       cfg.first_run,
                                                                       stream=BASIS_STREAM))
    return task, features


def reward_sources(cfg: DictConfig, reward: RewardModel) -> tuple[torch.Tensor, Any]:
    """``reward`` set from ``cfg.sources`` (refused as ``sources.*`` where the task cannot
    take them); returns each source's largest feature ``[R, N]`` and, where the planner's queue
    is seeded there, their priorities (else None)."""
    src, b = cfg.sources, reward.b
    with keys("sources."):
        rewards = torch.tensor(list(src.rewards), dtype=b.dtype, device=b.device)
        index = reward.set_reward_sources(
            torch.tensor(OmegaConf.to_container(src.states), dtype=b.dtype, device=b.device),
            rewards)  # [R, N]
    if not src.seed_queue:
        return index, None
    priority = (rewards.abs() if src.priority is None
                else torch.full_like(rewards, float(src.priority)))
    return index, priority.expand_as(index).clone()


def preflight(cfg: DictConfig, here: bool = True, made: dict | None = None) -> None:
    """What a job of ``cfg`` refuses before its first step, refused now (``ConfigError``): every
    value's rule, the task's and features' own checks (made for one run, on the CPU), the memory
    estimate and the reward sources. ``here``: the job runs on this machine (else what depends on
    the machine is left to its start there). ``made`` keeps each distinct task config's task and
    features for the next job of a sweep. A builder, model or planner of one's own is checked as
    the job starts."""
    validate(cfg, OmegaConf.get_type(cfg), here=here)
    dtype, cpu = getattr(torch, cfg.dtype), torch.device("cpu")
    made = {} if made is None else made
    key = preflight_key(cfg.env, cfg.seed, cfg.first_run, cfg.dtype)
    if key not in made:
        try:
            made[key] = task_and_features(cfg, 1, cpu, dtype)
        except ConfigError as err:
            made[key] = err
    if isinstance(made[key], ConfigError):
        raise made[key]
    task, features = made[key]
    plans = _plans(cfg)
    if here:
        fits_in_memory(cfg, features.n_units, task.n_actions, cfg.model if plans else None,
                       dtype, torch.device(cfg.device), say=False)
    if plans and cfg.reward_sources:
        with keys():
            reward_sources(cfg, RewardModel(features, task.n_actions, cfg.alpha))


def fits_in_memory(cfg: DictConfig, n_units: int, n_actions: int, model: Any,
                   dtype: torch.dtype, device: torch.device, say: bool = True) -> None:
    """Refuse ``runs`` (``ConfigError``, before anything of the learner is made) where the
    model's ``R x A x K x K`` matrices would not fit in the memory available now
    (``mixfs_torch.memory``); log the estimate where they do (``say``)."""
    need = memory.footprint(model, n_units, n_actions, torch.finfo(dtype).bits // 8)
    room = memory.available(device)
    if room is None or not need.per_run:
        return
    words = memory.refusal_words(need, cfg.runs, room)
    if words is not None:
        raise ConfigError(refusal("runs", cfg.runs, words))
    if say:
        log.info("memory: the model's matrices take about %s (%s per run: %s); %s available",
                 memory.size_text(need.total(cfg.runs)), memory.size_text(need.per_run),
                 need.words(), memory.size_text(room))


@has_twin
class Rollout:
    """Every run's task, features, agent, action stream and episode records, stepped at once:
    ``x [R, D]``, ``phi [R, K]``, ``episode [R]`` (episodes finished), ``returns``, ``lengths
    [R, E]``, ``active [R]``, ``dropped [R]``; and host-side counters for the hooks: ``steps``,
    ``ended`` (in the last step), ``episodes_done`` (over runs) and ``slowest`` (episodes every
    kept run has finished).
    """

    _STATE = ("x", "phi", "episode", "episode_return", "episode_length", "returns", "lengths",
              "terminations", "active", "dropped", "real_steps")

    def __init__(self, setup: Setup, episodes: int, streams: RunStreams) -> None:
        self.task, self.features, self.agent = setup.task, setup.features, setup.agent
        self.streams = streams
        self.runs, self.episodes = setup.features.runs, int(episodes)
        device, dtype = setup.features.centres.device, setup.features.centres.dtype
        self.x = self.task.reset()
        self.phi = self.features(self.x)
        # a task whose episodes all start from one state (the maze) says so: its features are
        # then computed once, not at every episode's start
        self._fixed_start = bool(getattr(self.task, "fixed_start", False))
        self._phi_start = self.phi.clone()
        self.episode = torch.zeros(self.runs, dtype=torch.long, device=device)
        self.episode_return = torch.zeros(self.runs, dtype=dtype, device=device)
        self.episode_length = torch.zeros_like(self.episode)
        self.returns = torch.zeros(self.runs, self.episodes, dtype=dtype, device=device)
        self.lengths = torch.zeros(self.runs, self.episodes, dtype=torch.long, device=device)
        # whether each episode ended by termination (the goal, or leaving the maze's area), not
        # by truncation
        self.terminations = torch.zeros(self.runs, self.episodes, dtype=torch.bool,
                                        device=device)
        self.active = torch.ones(self.runs, dtype=torch.bool, device=device)
        self.dropped = torch.zeros(self.runs, dtype=torch.bool, device=device)
        self.real_steps = torch.zeros((), dtype=torch.long, device=device)  # summed over runs
        self.steps = self.ended = self.episodes_done = self.slowest = 0
        self._all_dropped = False
        self._slots = torch.arange(self.runs, device=device) * self.episodes  # run r's episodes
        self._learned: list[torch.Tensor] | None = None  # the tensors the guard watches
        #: the compiled bookkeeping of ``step`` (mixfs_torch.kernels), or None for torch's
        self.kernels: kernels.Kernels | None = None

    @torch.inference_mode()
    def step(self) -> torch.Tensor:
        """One real step of every active run; returns the runs whose episode ended ``[R]``. In
        inference mode (a quarter of a step's time spared on a CPU); a model that learns by
        autograd leaves it for its own update."""
        active = self.active
        u = self.streams.next(active)
        action = self.agent.act(self.phi, u)
        x_next, reward, terminated, truncated = self.task.step(action, active)
        phi_next = self.features(x_next)
        # on termination the learning target is the zero vector, as in linear Dyna
        target = torch.where(terminated.unsqueeze(-1), 0.0, phi_next)
        self.agent.learn(Transition(x=self.x, phi=self.phi, action=action, reward=reward,
                                    x_next=x_next, phi_next=target, active=active))
        self.steps += 1
        # an episode's score is the task's own return, also where the learner had another signal
        scored = getattr(self.task, "task_reward", None)
        scored = reward if scored is None else scored
        if self.kernels is not None:
            fixed = self._fixed_start  # then the kernel gives the new episodes their features
            done, self.ended, slowest = self.kernels.record(
                scored, terminated, truncated, self.active, self.dropped, self.episode,
                self.episode_return, self.episode_length, self.returns, self.lengths,
                self.terminations, self.real_steps, phi_next if fixed else None,
                self._phi_start if fixed else None)
            if self.ended:
                self.episodes_done += self.ended
                self.slowest = 0 if self._all_dropped else slowest
                x_next, phi_next = self._restart(done, x_next, phi_next, phi_restarted=fixed)
            self.x, self.phi = x_next, phi_next
            return done
        self.episode_return += scored
        self.episode_length += active
        self.real_steps += active.sum()
        done = (terminated | truncated) & active
        self.ended = int(done.sum())  # the step's one sync of its own
        if self.ended:
            # each ended episode into its run's slot (the other runs write their slot back)
            slot = self._slots + self.episode.clamp(max=self.episodes - 1)
            for record, value in ((self.returns, self.episode_return),
                                  (self.lengths, self.episode_length),
                                  (self.terminations, terminated)):
                flat = record.view(-1)
                flat.scatter_(0, slot, torch.where(done, value, flat.take(slot)))
            self.episode_return.masked_fill_(done, 0.0)
            self.episode_length.masked_fill_(done, 0)
            self.episode += done
            self.active = (self.episode < self.episodes) & ~self.dropped
            self.episodes_done += self.ended
            self._count_slowest()
            x_next, phi_next = self._restart(done, x_next, phi_next)
        self.x, self.phi = x_next, phi_next
        return done

    def _restart(self, done: torch.Tensor, x_next: torch.Tensor, phi_next: torch.Tensor,
                 phi_restarted: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """The runs in ``done [R]`` back at a start: the state and features they go on from
        (``phi_restarted``: ``phi_next`` has the start's features already)."""
        x_next = torch.where(done.unsqueeze(-1), self.task.reset(done), x_next)
        if not phi_restarted:
            start = self._phi_start if self._fixed_start else self.features(x_next)
            phi_next = torch.where(done.unsqueeze(-1), start, phi_next)
        return x_next, phi_next

    def _count_slowest(self) -> None:
        self.slowest = 0 if self._all_dropped else int(
            torch.where(self.dropped, self.episodes, self.episode).min())

    @property
    def finished(self) -> bool:
        return not bool(self.active.any())

    def drop(self, runs: Sequence[int]) -> None:
        """Leave ``runs`` out: they stop stepping, and the curves and summaries skip them."""
        self.dropped[list(runs)] = True
        self.active = self.active & ~self.dropped
        self._all_dropped = bool(self.dropped.all())
        self._count_slowest()

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue bit for bit: learner, task, random streams, counters."""
        state = {name: getattr(self, name) for name in self._STATE}
        state.update(steps=self.steps, agent=self.agent.state_dict(),
                     features=self.features.state_dict(), env=self.task.state_dict(),
                     streams=self.streams.state_dict())
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name in self._STATE:
            if name == "terminations" and name not in state:
                continue  # checkpoints of earlier versions have none
            setattr(self, name, state[name].to(getattr(self, name).device))
        self.steps = int(state["steps"])
        self.agent.load_state_dict(state["agent"])
        self.features.load_state_dict(state["features"])
        with torch.inference_mode():  # the loaded basis at the start (the task is loaded next)
            self._phi_start = self.features(self.task.reset())
        self.task.load_state_dict(state["env"])
        self.streams.load_state_dict(state["streams"])
        self.episodes_done = int(self.episode.sum())
        self._all_dropped = bool(self.dropped.all())
        self._count_slowest()
        self._truth = None  # the loaded basis's columns are computed when next asked for

    @torch.inference_mode()
    def nonfinite(self) -> dict[int, list[str]]:
        """The runs whose learner state holds a NaN or an infinity, with the tensors that do.

        A cheap sentinel first: every learned per-run tensor summed to one number (one sync; one
        number per run once some run is dropped); only when it is not finite is every tensor
        inspected, run by run (an overflowing sum fires it too, and then finds nothing).
        """
        runs = self.runs
        if self._learned is None:
            named = [*self.agent.named_parameters(), *self.agent.named_buffers()]
            self._learned = [t for name, t in named
                             if t.is_floating_point() and t.dim() > 1 and t.shape[0] == runs
                             and not name.rsplit(".", 1)[-1].startswith("_")]
        if not bool(self.dropped.any()):
            if bool(torch.stack([t.sum() for t in self._learned]).sum().isfinite()):
                return {}
        else:
            sentinel = sum(t.reshape(runs, -1).sum(dim=1) for t in self._learned)
            if bool(torch.isfinite(sentinel[~self.dropped]).all()):
                return {}
        found: dict[int, list[str]] = {}
        for name, tensor in self.agent.state_dict().items():
            if not isinstance(tensor, torch.Tensor):
                continue  # a module's extra state (a planner's random streams)
            if tensor.is_floating_point() and tensor.dim() > 0 and tensor.shape[0] == runs:
                bad = ~torch.isfinite(tensor.reshape(runs, -1)).all(dim=1)
                for r in bad.nonzero().flatten().tolist():
                    found.setdefault(r, []).append(name)
        return {r: names for r, names in found.items() if not bool(self.dropped[r])}

    #: the true columns of the planner's matrix, ``[R, A, K, K]``, where kept (``matrix_errors``)
    _truth: torch.Tensor | None = None

    def matrix_errors(self, keep: bool = False) -> torch.Tensor | None:
        """The planner's transition matrix against the task, ``|F_a e_i - phi(T(c_i, a))|``,
        ``[R, A, K]`` (``models.matrix_error``); None without a model or where the task cannot
        be stepped from any state. ``keep``: keep the true columns for later calls (a job that
        measures every few episodes); without it, they are made an action at a time and let go
        unless kept already."""
        if not self.agent.plans or cannot_step_from(self.task) is not None:
            return None
        if self._truth is None and not keep:
            return errors_on_task(self.agent.model, self.task, self.features)
        if self._truth is None:
            self._truth = true_columns(self.task, self.features)
        return column_errors(self.agent.model, self._truth)

    def metrics(self, status: str, dropped_runs: list[dict[str, Any]]) -> dict[str, Any]:
        """The curves of the kept runs (of a stopped job, the episodes each completed) and, for a
        complete job, their AUC with a 95% bootstrap interval; the dropped runs in
        ``dropped_runs``."""
        kept = (~self.dropped).nonzero().flatten().tolist()
        episodes = self.episode.tolist()
        returns = self.returns.double().cpu()
        auc_mean, ci = None, [None, None]
        if status == "complete" and kept:
            auc = returns[kept].mean(dim=1).numpy()  # a run's mean return over all episodes
            lo, hi = bootstrap_ci(auc)
            auc_mean, ci = float(auc.mean()), [float(lo), float(hi)]
        errors = self.agent.model_errors()
        if errors is not None:  # and the planner's matrix against the task, per run
            matrix = self.matrix_errors()
            plain, visited = ((None, None) if matrix is None
                              else summaries(matrix, self.agent.feature_mass))
            errors.update(matrix_error=plain, matrix_error_visited=visited)
        return {
            "status": status,
            "agent": {**self.agent.identity(),
                      "kernels": kernels.paths(self.task, self.features, self.agent)},
            "task": self.task.settings(),
            "model_errors": None if errors is None else {
                name: None if value is None else value.double().cpu()[kept].tolist()
                for name, value in errors.items()},
            "returns": [returns[r, :episodes[r]].tolist() for r in kept],
            "lengths": [self.lengths[r, :episodes[r]].tolist() for r in kept],
            "terminated": [self.terminations[r, :episodes[r]].tolist() for r in kept],
            "auc_mean": auc_mean,
            "auc_ci95": ci,
            "runs_kept": kept,
            "dropped_runs": dropped_runs,
        }


class Loop:
    """The job: batched steps until every run has done its episodes, and hooks around them
    (before any hook writes, the numerical guard looks at the learner). ``record`` (the
    overrides, the config, the provenance) goes into the metrics and the checkpoints; ``fit()``
    returns the metrics and leaves them in ``result``.
    """

    def __init__(self, rollout: Rollout, hooks: Sequence[H.Hook] = (),
                 guard: H.NumericalGuard | None = None, record: dict[str, Any] | None = None,
                 progress: H.Progress | None = None) -> None:
        self.rollout, self.hooks, self.guard = rollout, list(hooks), guard
        self.record = record if record is not None else {}
        self.progress = progress if progress is not None else H.Progress()
        self.result: dict[str, Any] | None = None

    def fit(self) -> dict[str, Any]:
        run, guard = self.rollout, self.guard
        every = [guard, *self.hooks] if guard is not None else self.hooks
        # what exists now (torch, the learner) lives through the job: the garbage collector,
        # which each step's small tensors set off, need not walk it again and again
        gc.freeze()
        try:
            for hook in every:
                hook.on_fit_start(self)
            while not run.finished:
                run.step()
                if any(hook.due(self) for hook in every) and guard is not None:
                    if not guard.check(self):
                        continue  # back at an earlier step: what was due comes again
                for hook in self.hooks:
                    hook.on_step_end(self)
            self.result = self._metrics("complete")
            for hook in every:
                hook.on_fit_end(self)
        except H.JobStopped as stop:
            self.result = self._metrics(getattr(stop, "status", "stopped"))
            for hook in every:
                hook.on_stop(self, stop)
            raise
        finally:
            for hook in every:
                hook.teardown(self)
            gc.unfreeze()
        return self.result

    def _metrics(self, status: str) -> dict[str, Any]:
        return {**self.rollout.metrics(status, self.progress.dropped_runs), **self.record}


def rollout_from_config(cfg: DictConfig, device: torch.device, dtype: torch.dtype,
                        builder: Builder = build) -> Rollout:
    """``Rollout`` of ``builder(cfg)``'s setup, with each run's action stream of ``cfg.seed``."""
    streams = RunStreams(run_generators(cfg.seed, cfg.runs, cfg.first_run, stream=ACTION_STREAM),
                         dtype=dtype, device=device)
    setup = builder(cfg, device, dtype)
    compiled = job_kernels(cfg, device, dtype)
    # before the rollout computes its first features: a resumed job computes its start's
    # features again, on the same path
    kernels.attach(setup.task, setup.features, setup.agent, kernels=compiled)
    rollout = Rollout(setup, cfg.episodes, streams)
    kernels.attach(rollout, kernels=compiled)
    if rollout.agent.plans:  # the weights of the planner's matrix error (models.matrix_error)
        rollout.agent.count_feature_mass(lambda: rollout.active)
    return rollout


def job_kernels(cfg: DictConfig, device: torch.device,
                dtype: torch.dtype) -> kernels.Kernels | None:
    """The compiled kernels a job steps with (``cfg.kernels``), or None for the torch path."""
    if cfg.get("kernels", KernelPath.compiled) != KernelPath.compiled:
        return None
    return kernels.load(dtype, device, cfg.threads)


@dataclass
class Start:
    """Where a job starts: the config that runs, its folder and overrides, and either a
    checkpoint to continue from or, for a job that is already complete, its metrics."""

    cfg: DictConfig
    out: Path | None
    overrides: list[str]
    checkpoint: dict[str, Any] | None = None
    done: dict[str, Any] | None = None


def starting_point(cfg: DictConfig, job: Job) -> Start:
    """The job's start, as ``cfg.resume`` says (the project's own convention).

    - no ``resume``: a new job in Hydra's folder.
    - ``resume=<dir>``: that job continues from its checkpoint, with its own config and
      overrides, in its folder; a complete job is left as it is (a notice). Refused: a folder
      without a checkpoint, and an override that would change the job.
    - ``resume=auto``: the job's own folder (Hydra's, or, where the command did not name one,
      the folder the same command gave it before): complete, it is left as it is; stopped, it
      continues; not there yet, it starts. Refused: a stopped job that ran with other overrides.
    """
    resume = cfg.get("resume")
    overrides = without_resume(job.overrides)
    if not resume:
        return Start(cfg, job.output_dir, overrides)
    if resume == "auto":
        run_dir = job.previous_dir() or job.output_dir
        if run_dir is None:
            raise ConfigError(refusal("resume", resume, "auto only where the job has a folder "
                                      "(through the app), or the folder of a job"))
    else:
        run_dir = Path(resume)
    done = read_metrics(run_dir / H.METRICS)  # unreadable: its checkpoint decides
    done = done if done is not None and done.get("status") == "complete" else None
    checkpoint = None
    if done is None and (run_dir / H.CHECKPOINT).is_file():
        checkpoint = _read_checkpoint(run_dir / H.CHECKPOINT, resume)
    if done is None and checkpoint is None:
        if resume != "auto":
            raise ConfigError(refusal("resume", resume, "the folder of a stopped job, one that "
                                      f"holds {H.CHECKPOINT}"))
        fresh = cfg.copy()
        with open_dict(fresh):
            fresh.resume = None
        return Start(fresh, run_dir, overrides)
    before = done if done is not None else checkpoint
    ran_with = before.get("overrides")
    _unchanged(cfg, OmegaConf.create(before["config"]), overrides, ran_with, resume, run_dir)
    saved = OmegaConf.create(before["config"])
    return Start(saved, run_dir, list(ran_with) if ran_with is not None else overrides,
                 checkpoint, done)


class UnreadableCheckpoint(ConfigError, pickle.UnpicklingError):
    """A checkpoint that cannot be read (truncated, not a checkpoint, or holding what
    ``load_checkpoint`` refuses to unpickle): refused as a bad ``resume``, in one line naming
    the file. It is a ``pickle.UnpicklingError`` too, as a crafted file's refusal was."""


#: what a checkpoint holds beside the rollout's state (``rollout``, or ``navigation`` in
#: checkpoints of earlier versions)
_CHECKPOINT_KEYS = ("config", "progress")


def _read_checkpoint(path: Path, resume: str) -> dict[str, Any]:
    """The checkpoint at ``path``, or ``UnreadableCheckpoint`` where it cannot be read or does
    not hold a job's state: one line naming the file and why, and what to do (remove it to
    start the job again)."""
    try:
        checkpoint = load_checkpoint(path, map_location="cpu")
    except Exception as err:  # noqa: BLE001  (every way a file can be damaged: one refusal)
        # the error's first sentence (torch's go on with advice for its own API)
        first = next(iter(str(err).strip().splitlines()), "").split(". ")[0].rstrip(".")
        why = f"{type(err).__name__}: {first}" if first else type(err).__name__
    else:
        missing = [k for k in _CHECKPOINT_KEYS if not isinstance(checkpoint, dict)
                   or k not in checkpoint]
        if isinstance(checkpoint, dict) and not ({"rollout", "navigation"} & checkpoint.keys()):
            missing.append("rollout")
        if not missing:
            return checkpoint
        why = f"it holds no {', '.join(missing)}"
    size = path.stat().st_size
    raise UnreadableCheckpoint(refusal("resume", resume, f"{path} cannot be read as a job's "
                                       f"checkpoint ({why}; {size} bytes); remove it to start "
                                       "the job again"))


def _unchanged(cfg: DictConfig, saved: DictConfig, overrides: list[str],
               ran_with: list[str] | None, resume: str, run_dir: Path) -> None:
    """Refuse an override that would change the job being continued."""
    changed = []
    for item in overrides:
        key, _, value = item.lstrip("+~").partition("=")
        if key.startswith("hydra.") or key.startswith("hydra/") or \
                (ran_with is not None and item in ran_with):
            continue
        node_now, node_then = OmegaConf.select(cfg, key), OmegaConf.select(saved, key)
        if node_now is None or _plain(node_now) != _plain(node_then):
            shown = value if node_now is None else _plain(node_now)
            changed.append(refusal(key, shown, f"resume continues the job in {run_dir} as it "
                                   f"ran ({key} = {_plain(node_then)!r}); start a new job to "
                                   "change it"))
    if resume == "auto" and ran_with is not None and sorted(ran_with) != sorted(overrides):
        missing = sorted(set(ran_with) - set(overrides))
        if missing:
            changed.append(refusal("resume", resume, f"the same command as the job in {run_dir}"
                                   f", which also had {' '.join(missing)}"))
    if changed:
        raise ConfigError("\n".join(changed))


def _plain(node: Any) -> Any:
    return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node


def train(cfg: DictConfig, output_dir: str | Path | None = None, builder: Builder = build,
          job: Job | None = None) -> dict[str, Any]:
    """Run ``cfg.runs`` agents for ``cfg.episodes`` episodes each and return the metrics.

    Every value is checked first (``ConfigError`` before any work). The job writes into its
    folder (``output_dir``, or ``job.output_dir`` from the app) what its hooks write;
    ``cfg.resume`` continues a stopped job (``starting_point``), its provenance adding the
    segment."""
    job = job if job is not None else Job(Path(output_dir) if output_dir is not None else None)
    schema = OmegaConf.get_type(cfg)  # the resumed config is plain: check it against this
    schema = schema if dataclasses.is_dataclass(schema) else None
    # how to continue is the command's to say, not the checkpoint's config's
    resume, resume_code = cfg.get("resume"), cfg.get("resume_code", ResumeCode.refuse.value)
    start = starting_point(cfg, job)
    cfg, out = start.cfg, start.out
    if out is not None and job.output_dir is not None:
        job.use_dir(out)
    if start.done is not None:
        log.info("the job in %s is complete: nothing to do (its metrics are kept)", out)
        return start.done
    validate(cfg, schema)
    device, dtype = runtime(cfg)
    made = Provenance(device, job.command, (start.checkpoint or {}).get(PROVENANCE))
    rollout = rollout_from_config(cfg, device, dtype, builder)
    identity, task = rollout.agent.identity(), rollout.task.settings()
    if start.checkpoint is not None:
        same_code(made, code(identity), resume, resume_code, out)
    made.add_code(code(identity))
    progress = H.Progress()
    if start.checkpoint is not None:
        # "navigation": the rollout's state in checkpoints of earlier versions
        rollout.load_state_dict(start.checkpoint.get("rollout", start.checkpoint.get(
            "navigation")))
        progress = H.Progress.from_state(start.checkpoint["progress"])
        log.info("resuming %s at batched step %d", out, rollout.steps)
    record = {"overrides": start.overrides,
              "config": OmegaConf.to_container(cfg, resolve=True, enum_to_str=True),
              PROVENANCE: made.record}
    name = label(identity)
    unmeasured = cannot_step_from(rollout.task) if rollout.agent.plans else None
    if unmeasured is not None:
        log.info("no model/matrix_error nor model/matrix_error_visited (nor metrics.json's "
                 "model_errors.matrix_error): %s", unmeasured)
    hooks: list[H.Hook] = [H.WallClock(made)]  # first: the others save what it keeps
    if out is not None:
        if cfg.tensorboard:
            # the curves' and the pictures'
            writer = Writer(out, per_run=cfg.per_run_curves)
            writer.text(PROVENANCE, provenance_table(made.record))
            hooks.append(H.TensorBoard(writer, cfg.log_every,
                                       hparams=hparams(cfg, start.overrides, identity, task),
                                       metrics=partial(hparams_metrics,
                                                       last=cfg.last_episodes)))
            hooks.append(ValueImage(writer, cfg.image_every, task, name))
            hooks.append(MatrixError(writer, cfg.model_error_every, cfg.image_every, task, name))
        # the model's state rides in the checkpoint, and model_state.pt names the same file
        checkpoint = H.Checkpoint(out / H.CHECKPOINT, cfg.checkpoint_every,
                                  cfg.keep_checkpoint, extra=model_state)
        hooks += [checkpoint, ModelState(out, checkpoint), H.Results(out)]
    what = f" on {task['env']}" + (f" (map {task['map']})" if "map" in task else
                                   f" ({task['id']})" if "id" in task else "")
    paths = kernels.describe(rollout.task, rollout.features, rollout.agent,
                             asked=cfg.get("kernels", KernelPath.compiled) == KernelPath.compiled)
    hooks += [H.ProgressBar(name, what, start.overrides, out, cfg.progress_every, paths),
              H.Heartbeat(name, cfg.get("progress_seconds", 30)),
              # in a sweep the launching process says how to continue (app.SweepStop)
              H.StopOnSignal(hint=job.continue_hint(out) if out is not None and
                             job.sweep_dir is None else None, stop_file=job.stop_file)]
    loop = Loop(rollout, hooks, H.NumericalGuard(cfg.guard_every, cfg.on_nonfinite), record,
                progress)
    return loop.fit()


def same_code(made: Provenance, now: dict[str, dict[str, Any]], resume: str,
              resume_code: str, out: Path | None) -> None:
    """Refuse to resume a job whose own code changed since its checkpoint (``ConfigError``: a
    line per part, naming its class and both source digests), unless ``resume_code`` is
    ``continue``: then the job goes on with the new code, said in its log, and its provenance's
    ``code`` keeps both (``mixfs_torch.identity`` says what a class's code is)."""
    lines = []
    for part, then, code_now in made.changed_code(now):
        was, cls = then.get("class"), code_now.get("class")
        digests = f"source {short(then.get('source'))} then, {short(code_now.get('source'))} now"
        what = (f"the job in {out}: the {part}'s code changed since its checkpoint ({cls}: "
                f"{digests})" if was == cls else
                f"the job in {out}: the {part}'s class changed since its checkpoint ({was} "
                f"then, {cls} now; {digests})")
        if resume_code == ResumeCode.go_on.value:
            log.warning("%s; resume_code=continue: it goes on with the new code, and "
                        "provenance.code keeps both", what)
        else:
            lines.append(refusal("resume", resume, f"{what}; resume_code=continue goes on "
                                 "with the new code"))
    if lines:
        raise ConfigError("\n".join(lines))


def hparams(cfg: DictConfig, overrides: Sequence[str], identity: dict[str, Any],
            task: dict[str, Any]) -> dict[str, Any]:
    """What TensorBoard's HParams tab shows of a job: the seed, every key its overrides set (the
    keys a sweep varies), the agent, the sizes, the identity fields and the task, in that order
    (the tab's table shows the first five at first: ``logging.SHOWN_HPARAMS``)."""
    return {"seed": cfg.seed, **overridden(cfg, list(overrides)), "agent": label(identity),
            "runs": cfg.runs, "episodes": cfg.episodes,
            **{f"agent.{k}": scalar(v) for k, v in identity.items()},
            **{f"task.{k}": scalar(v) for k, v in task.items()}}


def hparams_metrics(result: dict[str, Any], last: int) -> dict[str, float]:
    """``hparams/auc`` and ``hparams/last20_return`` (the mean return of every kept run's last
    ``last`` episodes), for a job where some run completed."""
    if result.get("auc_mean") is None:
        return {}
    tail = [sum(r[-last:]) / len(r[-last:]) for r in result["returns"]]
    return {"hparams/auc": result["auc_mean"],
            f"hparams/last{last}_return": sum(tail) / len(tail)}


def summary(metrics: dict[str, Any]) -> str:
    """A few lines for the terminal: the AUC with its interval and the last episodes."""
    lines = [f"{label(metrics['agent'])}: {len(metrics['returns'])} runs x "
             f"{metrics['config']['episodes']} episodes",
             f"  AUC (mean return over all episodes): {H.auc_text(metrics)}"]
    if metrics.get("overrides"):
        lines.append(f"  overrides: {' '.join(metrics['overrides'])}")
    if metrics["dropped_runs"]:
        lines.append(f"  dropped (non-finite): runs {[d['run'] for d in metrics['dropped_runs']]}")
    if metrics["returns"]:
        returns = torch.tensor(metrics["returns"])
        lengths = torch.tensor(metrics["lengths"], dtype=torch.float64)
        tail = min(metrics["config"]["last_episodes"], returns.shape[1])
        last = returns[:, -tail:]
        if metrics["task"].get("env") == "maze2d":  # only the goal's +1 makes a return positive
            ends = f"goal reached in {(last > 0).double().mean():.0%}"
        else:
            ended = torch.tensor(metrics["terminated"], dtype=torch.float64)[:, -tail:]
            ends = f"terminated (not truncated) in {ended.mean():.0%}"
        lines.append(f"  last {tail} episodes: mean return {last.mean():.4f}, mean length "
                     f"{lengths[:, -tail:].mean():.1f}, {ends}")
    return "\n".join(lines)
