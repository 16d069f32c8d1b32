"""Figs. 4 and 5: learning curves of Q(0), Dyna-MG(Simple) and Dyna-MG(MixFS) in the 2-D maze.

All runs step at once. A run whose episode ends starts its next one on the following step, with
its own episode counter, so no run waits for the slowest; a run that has finished all its
episodes waits, masked, until the others are done. Every run does exactly ``cfg.episodes``
episodes.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from tqdm.auto import tqdm

from mixfs_torch import config as C
from mixfs_torch.agent import DynaAgent, DynaMG, LinearQ
from mixfs_torch.envs.maze2d import MAPS, BatchedMaze2D
from mixfs_torch.features import NGnet
from mixfs_torch.logging import Writer, write_json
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
    C.require(cfg, "env.map", lambda v: v in MAPS, " or ".join(MAPS))
    C.require(cfg, "env.walls",
              lambda v: v is None or all(len(s) == 4 and all(C.is_number(c) for c in s)
                                         for s in v),
              "null, or a list of [x1, y1, x2, y2] segments of 4 numbers each")
    C.require(cfg, "env.features.noise", lambda v: C.is_number(v) and v >= 0, "a number >= 0")
    C.require(cfg, "log_every", lambda v: C.is_int(v) and v >= 1, "an integer >= 1")
    return device, dtype


def label(cfg: DictConfig, agent: DynaAgent) -> str:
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
    env_kwargs = {k: v for k, v in OmegaConf.to_container(env_cfg, resolve=True).items()
                  if k != "features"}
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
        zeros = torch.zeros(runs, dtype=dtype, device=device)
        self.episode = torch.zeros(runs, dtype=torch.long, device=device)
        self.episode_return, self.episode_length = zeros.clone(), torch.zeros_like(self.episode)
        self.returns = torch.zeros(runs, episodes, dtype=dtype, device=device)
        self.lengths = torch.zeros(runs, episodes, dtype=torch.long, device=device)
        self.active = torch.ones(runs, dtype=torch.bool, device=device)
        self.steps = 0  # batched steps
        self.real_steps = torch.zeros((), dtype=torch.long, device=device)  # summed over runs
        self._runs = torch.arange(runs, device=device)

    def step(self) -> torch.Tensor:
        """One real step of every active run; returns the runs whose episode ended ``[R]``."""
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
        if bool(done.any()):
            runs, ep = self._runs[done], self.episode[done]
            self.returns[runs, ep] = self.episode_return[done]
            self.lengths[runs, ep] = self.episode_length[done]
            self.episode_return[done] = 0.0
            self.episode_length[done] = 0
            self.episode += done
            self.active = self.episode < self.cfg.episodes
            x_next = torch.where(done.unsqueeze(-1), self.env.reset(done), x_next)
            phi_next = torch.where(done.unsqueeze(-1), self.features(x_next), phi_next)
        self.x, self.phi = x_next, phi_next
        return done

    @property
    def finished(self) -> bool:
        return not bool(self.active.any())


def train(cfg: DictConfig, output_dir: str | Path | None = None) -> dict[str, Any]:
    """Run ``cfg.runs`` agents for ``cfg.episodes`` episodes each and return the metrics (also
    written to ``output_dir/metrics.json``, with TensorBoard curves and ``final_state.pt``)."""
    device, dtype = validate(cfg)
    nav = Navigation(cfg, device, dtype)
    name = label(cfg, nav.agent)
    writer = Writer(output_dir if output_dir is not None and cfg.tensorboard else None,
                    per_run=cfg.per_run_curves)
    logged = 0  # episodes whose mean over runs is in TensorBoard
    t0 = last_time = time.perf_counter()
    last_real = 0
    with tqdm(total=cfg.runs * cfg.episodes, desc=f"{name} x{cfg.runs} runs", unit="ep",
              disable=None, leave=False) as bar:
        while not nav.finished:
            done = nav.step()
            if bool(done.any()):
                bar.update(int(done.sum()))
                if cfg.per_run_curves and writer.per_run:
                    for r in nav._runs[done].tolist():
                        e = int(nav.episode[r]) - 1
                        writer.scalar(f"charts/episodic_return/run_{r:02d}",
                                      nav.returns[r, e], e)
                ready = int(nav.episode.min())
                for e in range(logged, ready):
                    writer.scalar("charts/episodic_return", nav.returns[:, e].mean(), e)
                    writer.scalar("charts/episodic_length", nav.lengths[:, e].double().mean(), e)
                logged = ready
            if nav.steps % cfg.log_every == 0:
                now, real = time.perf_counter(), int(nav.real_steps)
                writer.scalar("time/steps_per_second", (real - last_real) / (now - last_time),
                              nav.steps)
                last_time, last_real = now, real
                if nav.agent.plans:
                    writer.scalar("planner/updates", nav.agent.planner.updates.double().mean(),
                                  nav.steps)
    elapsed = time.perf_counter() - t0
    returns = nav.returns.double().cpu()
    auc = returns.mean(dim=1).numpy()  # a run's mean return over all episodes
    lo, hi = bootstrap_ci(auc)
    maze = {"walls": nav.env.walls.tolist(), "start": list(cfg.env.start),
            "goal": list(cfg.env.goal), "goal_radius": cfg.env.goal_radius,
            "bound": cfg.env.bound}
    metrics = {
        "label": name,
        "returns": returns.tolist(),
        "lengths": nav.lengths.cpu().tolist(),
        "auc_mean": float(auc.mean()),
        "auc_ci95": [float(lo), float(hi)],
        "maze": maze,
        "config": OmegaConf.to_container(cfg, resolve=True),
    }
    total_steps = int(nav.lengths.sum())
    log.info("%s: AUC %.4f [%.4f, %.4f] over %d runs x %d episodes; %d real steps in %.1f s "
             "(%.0f per second)", name, metrics["auc_mean"], lo, hi, cfg.runs, cfg.episodes,
             total_steps, elapsed, total_steps / elapsed)
    if output_dir is not None:
        out = Path(output_dir)
        torch.save({"theta": nav.agent.q.theta.cpu(), "centres": nav.features.centres.cpu(),
                    "covariances": nav.features.covariances.cpu()}, out / "final_state.pt")
        writer.hparams(_flat_hparams(cfg, name), {"hparams/auc": metrics["auc_mean"]})
        write_json(out / "metrics.json", metrics)
    writer.close()
    return metrics


def _flat_hparams(cfg: DictConfig, name: str) -> dict[str, Any]:
    flat = {"agent": name, "runs": cfg.runs, "episodes": cfg.episodes, "seed": cfg.seed}
    for key in ("gamma", "alpha", "tau", "n_plan", "th1", "th2", "reward_sources"):
        flat[key] = cfg[key]
    flat["env.map"] = cfg.env.map
    return flat


def summary(metrics: dict[str, Any]) -> str:
    """A few lines for the terminal: the AUC with its interval and the last episodes."""
    returns = torch.tensor(metrics["returns"])
    lengths = torch.tensor(metrics["lengths"], dtype=torch.float64)
    runs, episodes = returns.shape
    tail = min(20, episodes)
    lo, hi = metrics["auc_ci95"]
    last = returns[:, -tail:]
    return "\n".join([
        f"{metrics['label']}: {runs} runs x {episodes} episodes",
        f"  AUC (mean return over all episodes): {metrics['auc_mean']:.4f}  95% CI [{lo:.4f}, "
        f"{hi:.4f}]",
        f"  last {tail} episodes: mean return {last.mean():.4f}, mean length "
        f"{lengths[:, -tail:].mean():.1f}, goal reached in {(last > 0).double().mean():.0%}",
    ])
