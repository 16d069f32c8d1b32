"""Figs. 4 and 5: learning curves of Q(0), Dyna-MG(Simple) and Dyna-MG(MixFS) in the 2-D maze.

All runs step at once. A run whose episode ends starts its next one on the following step, with
its own episode counter, so no run waits for the slowest; a run that has finished all its
episodes waits, masked, until the others are done. Every run does exactly ``cfg.episodes``
episodes.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import time
from pathlib import Path
from typing import Any

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from tqdm.auto import tqdm

from mixfs_torch import config as C
from mixfs_torch.agent import DynaAgent, DynaMG, LinearQ
from mixfs_torch.app import JobStopped
from mixfs_torch.envs.maze2d import MAPS, BatchedMaze2D
from mixfs_torch.features import NGnet
from mixfs_torch.logging import Writer, load_checkpoint, save_checkpoint, write_json
from mixfs_torch.models import RewardModel, Transition
from mixfs_torch.seeding import RunStreams, run_generators
from mixfs_torch.stats import bootstrap_ci

log = logging.getLogger(__name__)

BASIS_STREAM, ACTION_STREAM = 0, 1


def validate(cfg: DictConfig) -> tuple[torch.device, torch.dtype]:
    """Every value this experiment reads, checked before any work."""
    device, dtype = C.check_common(cfg)
    C.check_model(cfg)
    C.require(cfg, "episodes", lambda v: C.is_int(v) and v >= 1, "an integer >= 1")
    C.require(cfg, "gamma", lambda v: C.is_number(v) and 0 <= v < 1, "a number in [0, 1)")
    C.require(cfg, "tau", lambda v: C.is_number(v) and v > 0, "a number > 0")
    C.require(cfg, "n_plan", lambda v: C.is_int(v) and v >= 0, "an integer >= 0")
    for key in ("th1", "th2"):
        C.require(cfg, key, lambda v: C.is_number(v) and 0 <= v <= 1, "a number in [0, 1]")
    C.require(cfg, "reward_sources", lambda v: isinstance(v, bool), "true or false")
    C.require(cfg, "sources.states",
              lambda v: len(v) >= 1 and all(len(s) == 2 and all(C.is_number(c) for c in s)
                                            for s in v),
              "a non-empty list of [x1, x2] points")
    C.require(cfg, "sources.rewards",
              lambda v: len(v) == len(cfg.sources.states) and all(C.is_number(r) for r in v),
              "one number per source state")
    C.require(cfg, "env.map", lambda v: v in MAPS, " or ".join(MAPS))
    C.require(cfg, "env.walls",
              lambda v: v is None or all(len(s) == 4 and all(C.is_number(c) for c in s)
                                         for s in v),
              "null, or a list of [x1, y1, x2, y2] segments of 4 numbers each")
    C.require(cfg, "env.features.noise", lambda v: C.is_number(v) and v >= 0, "a number >= 0")
    C.require(cfg, "log_every", lambda v: C.is_int(v) and v >= 1, "an integer >= 1")
    C.require(cfg, "checkpoint_every", lambda v: C.is_int(v) and v >= 1, "an integer >= 1")
    C.require(cfg, "on_nonfinite", lambda v: v in ("stop", "drop"), "stop or drop")
    return device, dtype


def label(agent: DynaAgent) -> str:
    """The agent's name in figures and tables: ``Q(0)``, ``Dyna-MG(Simple)``, ..."""
    if not agent.plans:
        return "Q(0)"
    return f"Dyna-MG({agent.model.label.replace(' (autograd)', ', autograd')})"


def build(cfg: DictConfig, device: torch.device, dtype: torch.dtype):
    """The basis, the batched maze and the agent of every run."""
    runs, env_cfg = cfg.runs, cfg.env
    generators = run_generators(cfg.seed, runs, cfg.first_run, stream=BASIS_STREAM)
    bound = env_cfg.bound
    features = NGnet.grid(runs, list(env_cfg.features.n_per_axis), low=[-bound, -bound],
                          high=[bound, bound], std_scale=env_cfg.features.std_scale,
                          noise=env_cfg.features.noise, generators=generators, dtype=dtype,
                          device=device)
    env_kwargs = OmegaConf.to_container(env_cfg, resolve=True, enum_to_str=True)
    env_kwargs.pop("features")
    env: BatchedMaze2D = instantiate(env_kwargs, runs=runs, dtype=dtype, device=device)
    n_actions, n_units = 4, features.n_units
    q = LinearQ(runs, n_actions, n_units, cfg.alpha, cfg.gamma, cfg.tau, dtype, device)
    model = reward = planner = None
    if cfg.planner.get("_target_") and cfg.n_plan > 0:
        model = instantiate(cfg.model, features=features, n_actions=n_actions)
        reward = RewardModel(features, n_actions, cfg.alpha)
        planner: DynaMG = instantiate(cfg.planner, runs=runs, n_units=n_units, dtype=dtype,
                                      device=device)
        if cfg.reward_sources:
            src = cfg.sources
            states = torch.tensor(src.states, dtype=dtype, device=device)
            rewards = torch.tensor(src.rewards, dtype=dtype, device=device)
            index = reward.set_reward_sources(states, rewards)  # [R, N]
            if src.seed_queue:
                prio = rewards.abs() if src.priority is None else torch.full_like(
                    rewards, float(src.priority))
                planner.put(index, prio.expand_as(index).clone())
    return features, env, DynaAgent(q, model, reward, planner)


class Navigation:
    """The state of a navigation job between two batched steps (all of it checkpointable)."""

    def __init__(self, cfg: DictConfig, device: torch.device, dtype: torch.dtype) -> None:
        self.cfg = cfg
        runs, episodes = cfg.runs, cfg.episodes
        self.features, self.env, self.agent = build(cfg, device, dtype)
        self.streams = RunStreams(run_generators(cfg.seed, runs, cfg.first_run,
                                                 stream=ACTION_STREAM), dtype=dtype,
                                  device=device)
        self.x = self.env.reset()
        self.phi = self.features(self.x)
        self._phi_start = self.phi.clone()  # every episode starts here
        zeros = torch.zeros(runs, dtype=dtype, device=device)
        self.episode = torch.zeros(runs, dtype=torch.long, device=device)
        self.episode_return, self.episode_length = zeros.clone(), torch.zeros_like(self.episode)
        self.returns = torch.zeros(runs, episodes, dtype=dtype, device=device)
        self.lengths = torch.zeros(runs, episodes, dtype=torch.long, device=device)
        self.active = torch.ones(runs, dtype=torch.bool, device=device)
        self.dropped = torch.zeros(runs, dtype=torch.bool, device=device)
        self.episodes = int(episodes)
        self.ended = 0  # episodes that ended in the last step, summed over runs
        self.steps = 0  # batched steps
        self.real_steps = torch.zeros((), dtype=torch.long, device=device)  # summed over runs
        self._runs = torch.arange(runs, device=device)
        self._slots = self._runs * episodes  # where run r's episodes start in returns.view(-1)
        self._learned: list[torch.Tensor] | None = None  # the tensors the guard watches

    @torch.inference_mode()
    def step(self) -> torch.Tensor:
        """One real step of every active run; returns the runs whose episode ended ``[R]``.

        It runs in inference mode, which spares every tensor operation autograd's bookkeeping
        (a quarter of a step's time on a CPU); a model that learns by autograd leaves it for
        its own update.
        """
        active = self.active
        u = self.streams.next(active)
        action = self.agent.act(self.phi, u)
        x_next, reward, terminated, truncated = self.env.step(action, active)
        phi_next = self.features(x_next)
        # on termination the learning target is the zero vector (SPEC 4)
        target = torch.where(terminated.unsqueeze(-1), 0.0, phi_next)
        self.agent.learn(Transition(x=self.x, phi=self.phi, action=action, reward=reward,
                                    x_next=x_next, phi_next=target, active=active))
        self.episode_return += reward
        self.episode_length += active
        self.steps += 1
        self.real_steps += active.sum()
        done = (terminated | truncated) & active
        self.ended = int(done.sum())  # the step's one sync of its own
        if self.ended:
            # each ended episode into its run's slot (the other runs write their slot back)
            slot = self._slots + self.episode.clamp(max=self.episodes - 1)
            for record, value in ((self.returns, self.episode_return),
                                  (self.lengths, self.episode_length)):
                flat = record.view(-1)
                flat.scatter_(0, slot, torch.where(done, value, flat.take(slot)))
            self.episode_return.masked_fill_(done, 0.0)
            self.episode_length.masked_fill_(done, 0)
            self.episode += done
            self.active = (self.episode < self.episodes) & ~self.dropped
            x_next = torch.where(done.unsqueeze(-1), self.env.reset(done), x_next)
            phi_next = torch.where(done.unsqueeze(-1), self._phi_start, phi_next)
        self.x, self.phi = x_next, phi_next
        return done

    @property
    def finished(self) -> bool:
        return not bool(self.active.any())

    _LOOP_STATE = ("x", "phi", "episode", "episode_return", "episode_length", "returns",
                   "lengths", "active", "dropped", "real_steps")

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue bit for bit: learner, maze, random streams, counters."""
        state = {name: getattr(self, name) for name in self._LOOP_STATE}
        state.update(steps=self.steps, agent=self.agent.state_dict(),
                     features=self.features.state_dict(), env=self.env.state_dict(),
                     streams=self.streams.state_dict())
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name in self._LOOP_STATE:
            setattr(self, name, state[name].to(getattr(self, name).device))
        self.steps = int(state["steps"])
        self.agent.load_state_dict(state["agent"])
        self.features.load_state_dict(state["features"])
        with torch.inference_mode():  # the loaded basis at the start (the maze is loaded next)
            self._phi_start = self.features(self.env.reset())
        self.env.load_state_dict(state["env"])
        self.streams.load_state_dict(state["streams"])

    @torch.inference_mode()
    def nonfinite(self) -> dict[int, list[str]]:
        """The runs whose learner state holds a NaN or an infinity, with the tensors that do.

        A cheap sentinel first: every learned per-run tensor summed to one number (a NaN or an
        infinity anywhere makes the sum non-finite), one full reduction per tensor and a single
        sync per step. Only when it fires is every tensor inspected, run by run (a sum that
        overflows from finite values fires it too, and then finds nothing). Once some run has
        been dropped, the sentinel is one number per run, and the dropped ones are left out.
        """
        runs = self.agent.q.theta.shape[0]
        if self._learned is None:
            self._learned = [t for name, t in self.agent.named_buffers()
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
            if tensor.is_floating_point() and tensor.dim() > 0 and tensor.shape[0] == runs:
                bad = ~torch.isfinite(tensor.reshape(runs, -1)).all(dim=1)
                for r in bad.nonzero().flatten().tolist():
                    found.setdefault(r, []).append(name)
        return {r: names for r, names in found.items() if not bool(self.dropped[r])}


CHECKPOINT = "checkpoint.pt"


class Stopped(JobStopped):
    """The job got SIGINT or SIGTERM; its checkpoint lets ``resume=<run dir>`` continue it."""

    def __init__(self, message: str, signum: int) -> None:
        super().__init__(message)
        self.exit_code = 128 + signum


class NonFiniteError(JobStopped, FloatingPointError):
    """A run's learner state became NaN or infinite (``on_nonfinite=stop``)."""


@contextlib.contextmanager
def _catch_signals():
    """Turn SIGINT and SIGTERM into a flag the loop checks between two steps."""
    caught: list[signal.Signals] = []

    def handler(signum, _frame):
        caught.append(signal.Signals(signum))

    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            previous[sig] = signal.signal(sig, handler)
        except ValueError:  # not the main thread (some launchers): no graceful stop there
            pass
    try:
        yield caught
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def train(cfg: DictConfig, output_dir: str | Path | None = None) -> dict[str, Any]:
    """Run ``cfg.runs`` agents for ``cfg.episodes`` episodes each and return the metrics.

    With ``output_dir``, the job writes there: ``metrics.json``, TensorBoard curves,
    ``final_state.pt`` and ``checkpoint.pt`` (every ``checkpoint_every`` episodes of the slowest
    run, and on SIGINT / SIGTERM). With ``cfg.resume = <run dir>``, the job of that directory
    continues from its checkpoint, with that job's config, and finishes in that directory.
    """
    resumed = None
    if cfg.get("resume"):
        run_dir = Path(cfg.resume)
        resumed = load_checkpoint(run_dir / CHECKPOINT, map_location="cpu")
        cfg = OmegaConf.create(resumed["config"])
        output_dir = run_dir
        log.info("resuming %s at batched step %d", run_dir, resumed["navigation"]["steps"])
    device, dtype = validate(cfg)
    nav = Navigation(cfg, device, dtype)
    progress = {"tb_logged": 0, "next_checkpoint": cfg.checkpoint_every, "dropped_runs": []}
    if resumed is not None:
        nav.load_state_dict(resumed["navigation"])
        progress = resumed["progress"]
    name = label(nav.agent)
    out = Path(output_dir) if output_dir is not None else None
    writer = Writer(out if out is not None and cfg.tensorboard else None,
                    per_run=cfg.per_run_curves)

    def checkpoint() -> None:
        if out is not None:
            save_checkpoint(out / CHECKPOINT, {
                "config": OmegaConf.to_container(cfg, resolve=True, enum_to_str=True),
                "navigation": nav.state_dict(), "progress": progress})

    def partial(status: str) -> dict[str, Any]:
        metrics = _metrics(cfg, nav, name, progress, status)
        if out is not None:
            write_json(out / "metrics.json", metrics)
        checkpoint()
        writer.close()
        return metrics

    t0 = last_time = time.perf_counter()
    last_real = real_at_start = int(nav.real_steps)
    done_before = int(nav.episode.sum())
    # the state last found finite, and its step: the guard goes back to it on a hit
    checked = (nav.steps, _clone(nav.state_dict()))

    def guard() -> bool:
        """The numerical guard, at the exact step where a tensor went bad: on a hit, the job
        goes back to the state last found finite and takes the steps since one at a time,
        checking each (the steps replay bit for bit). Returns whether it went back."""
        nonlocal checked
        bad, went_back, hit_at = nav.nonfinite(), False, nav.steps
        if bad and hit_at > checked[0] + 1:
            nav.load_state_dict(_clone(checked[1]))
            went_back = True
            bad = {}
            while not bad and nav.steps < hit_at:  # (bounded: a GPU may not replay exactly)
                nav.step()
                bad = nav.nonfinite()
        if bad:
            _handle_nonfinite(cfg, nav, bad, progress, partial)
        checked = (nav.steps, _clone(nav.state_dict()))
        bar.update(int(nav.episode.sum()) - bar.n)
        return went_back

    with _catch_signals() as caught, tqdm(total=cfg.runs * cfg.episodes, initial=done_before,
                                          desc=f"{name} x{cfg.runs} runs", unit="ep",
                                          disable=None, leave=False) as bar:
        log_every, checkpoint_every = int(cfg.log_every), int(cfg.checkpoint_every)
        while not nav.finished:
            nav.step()
            # the guard runs every GUARD_EVERY steps, and before anything leaves the job
            logs = nav.steps % log_every == 0
            ready = checkpoint_due = False
            if nav.ended:
                kept = ~nav.dropped
                ready = bool(kept.any()) and int(nav.episode[kept].min()) > progress["tb_logged"]
                checkpoint_due = int(nav.episode.min()) >= progress["next_checkpoint"]
            if (nav.steps - checked[0] >= GUARD_EVERY or nav.finished or caught or logs or ready
                    or checkpoint_due):
                if guard():  # now at an earlier step: what was due waits for a later one
                    ready = checkpoint_due = logs = False
            if ready:
                _log_episodes(writer, nav, progress)
            if checkpoint_due:
                progress["next_checkpoint"] += checkpoint_every
                checkpoint()
            if logs:
                now, real = time.perf_counter(), int(nav.real_steps)
                writer.scalar("time/steps_per_second", (real - last_real) / (now - last_time),
                              nav.steps)
                last_time, last_real = now, real
                if nav.agent.plans:
                    writer.scalar("planner/updates", nav.agent.planner.updates.double().mean(),
                                  nav.steps)
            if caught:
                partial(f"stopped by {caught[0].name}")
                raise Stopped(f"stopped by {caught[0].name} at batched step {nav.steps}; "
                              f"continue with resume={out}", caught[0].value)
    elapsed = time.perf_counter() - t0
    metrics = _metrics(cfg, nav, name, progress, "complete")
    total_steps = int(nav.real_steps)
    log.info("%s: AUC %s over %d of %d runs x %d episodes; %d real steps in %.1f s "
             "(%.0f per second)", name, _auc_text(metrics), len(metrics["runs_kept"]), cfg.runs,
             cfg.episodes, total_steps, elapsed,
             (total_steps - real_at_start) / max(elapsed, 1e-9))
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        torch.save({"theta": nav.agent.q.theta.cpu(), "centres": nav.features.centres.cpu(),
                    "covariances": nav.features.covariances.cpu()}, out / "final_state.pt")
        if metrics["auc_mean"] is not None:  # None: every run was dropped
            writer.hparams(_flat_hparams(cfg, name), {"hparams/auc": metrics["auc_mean"]})
        write_json(out / "metrics.json", metrics)
        checkpoint()
    writer.close()
    return metrics


#: batched steps between two checks of the numerical guard (a hit is replayed to its exact step)
GUARD_EVERY = 32


def _clone(state: Any) -> Any:
    """A copy of a state dict that later steps do not change."""
    if isinstance(state, torch.Tensor):
        return state.clone()
    if isinstance(state, dict):
        return {k: _clone(v) for k, v in state.items()}
    if isinstance(state, (list, tuple)):
        return type(state)(_clone(v) for v in state)
    return state


def _handle_nonfinite(cfg, nav: Navigation, bad: dict[int, list[str]], progress, partial) -> None:
    for r, names in sorted(bad.items()):
        where = (f"run {r} became non-finite at batched step {nav.steps} (episode "
                 f"{int(nav.episode[r])}) in {', '.join(names)}")
        if cfg.on_nonfinite == "stop":
            log.error("%s; stopping", where)
            partial("stopped: non-finite")
            raise NonFiniteError(where)
        log.warning("%s; dropping the run and going on with the others", where)
        progress["dropped_runs"].append({"run": r, "step": nav.steps,
                                         "episode": int(nav.episode[r]), "tensors": names})
        nav.dropped[r] = True
    nav.active = nav.active & ~nav.dropped


def _log_episodes(writer: Writer, nav: Navigation, progress) -> None:
    """Return and length of every episode that all kept runs have finished: the mean over runs
    and, with ``per_run_curves``, each run's, one TensorBoard event per episode."""
    kept = ~nav.dropped
    ready = int(nav.episode[kept].min()) if bool(kept.any()) else 0
    if ready <= progress["tb_logged"]:
        return
    episodes = slice(progress["tb_logged"], ready)
    runs = kept.nonzero().flatten().tolist()
    returns = nav.returns[kept, episodes].double().cpu()
    lengths = nav.lengths[kept, episodes].double().cpu()
    mean_return, mean_length = returns.mean(0).tolist(), lengths.mean(0).tolist()
    returns, lengths = returns.T.tolist(), lengths.T.tolist()
    for n, e in enumerate(range(progress["tb_logged"], ready)):
        values = {"charts/episodic_return": mean_return[n],
                  "charts/episodic_length": mean_length[n]}
        if writer.per_run:
            values.update({f"charts/episodic_return/run_{r:02d}": v
                           for r, v in zip(runs, returns[n], strict=True)})
            values.update({f"charts/episodic_length/run_{r:02d}": v
                           for r, v in zip(runs, lengths[n], strict=True)})
        writer.scalars(values, e)
    progress["tb_logged"] = ready


def _metrics(cfg: DictConfig, nav: Navigation, name: str, progress, status: str) -> dict:
    """``metrics.json``: the curves of the kept runs, their AUC with a 95% bootstrap interval.

    While a job is unfinished (stopped), each run lists only the episodes it completed and the
    AUC is null. Dropped runs are left out of the curves and listed under ``dropped_runs``.
    """
    kept = (~nav.dropped).nonzero().flatten().tolist()
    episodes = nav.episode.tolist()
    returns = nav.returns.double().cpu()
    complete = status == "complete"
    curves = [returns[r, :episodes[r]].tolist() for r in kept]
    lengths = [nav.lengths[r, :episodes[r]].tolist() for r in kept]
    auc_mean, ci = None, [None, None]
    if complete and kept:
        auc = returns[kept].mean(dim=1).numpy()  # a run's mean return over all episodes
        lo, hi = bootstrap_ci(auc)
        auc_mean, ci = float(auc.mean()), [float(lo), float(hi)]
    return {
        "label": name,
        "status": status,
        "returns": curves,
        "lengths": lengths,
        "auc_mean": auc_mean,
        "auc_ci95": ci,
        "runs_kept": kept,
        "dropped_runs": progress["dropped_runs"],
        "maze": {"walls": nav.env.walls.tolist(), "start": list(cfg.env.start),
                 "goal": list(cfg.env.goal), "goal_radius": cfg.env.goal_radius,
                 "bound": cfg.env.bound},
        "config": OmegaConf.to_container(cfg, resolve=True, enum_to_str=True),
    }


def _flat_hparams(cfg: DictConfig, name: str) -> dict[str, Any]:
    flat = {"agent": name, "runs": cfg.runs, "episodes": cfg.episodes, "seed": cfg.seed}
    for key in ("gamma", "alpha", "tau", "n_plan", "th1", "th2", "reward_sources"):
        flat[key] = cfg[key]
    flat["env.map"] = cfg.env.map
    return flat


def _auc_text(metrics: dict[str, Any]) -> str:
    if metrics["auc_mean"] is None:
        return "none (no run completed)"
    lo, hi = metrics["auc_ci95"]
    return f"{metrics['auc_mean']:.4f}  95% CI [{lo:.4f}, {hi:.4f}]"


def summary(metrics: dict[str, Any]) -> str:
    """A few lines for the terminal: the AUC with its interval and the last episodes."""
    lines = [f"{metrics['label']}: {len(metrics['returns'])} runs x "
             f"{metrics['config']['episodes']} episodes",
             f"  AUC (mean return over all episodes): {_auc_text(metrics)}"]
    if metrics["dropped_runs"]:
        lines.append(f"  dropped (non-finite): runs {[d['run'] for d in metrics['dropped_runs']]}")
    if metrics["returns"]:
        returns = torch.tensor(metrics["returns"])
        lengths = torch.tensor(metrics["lengths"], dtype=torch.float64)
        tail = min(20, returns.shape[1])
        last = returns[:, -tail:]
        lines.append(f"  last {tail} episodes: mean return {last.mean():.4f}, mean length "
                     f"{lengths[:, -tail:].mean():.1f}, goal reached in "
                     f"{(last > 0).double().mean():.0%}")
    return "\n".join(lines)
