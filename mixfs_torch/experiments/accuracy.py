"""Fig. 2: the RMS error of the predicted next feature vector against the number of samples.

Each run trains one model on-line on its own stream of samples ``x ~ U(-2.5, 2.5)`` and is
evaluated on the 251-point grid after its first ``N`` samples, for every ``N`` in
``cfg.n_samples`` (a model evaluated after its first N samples of a stream *is* a run
with N samples).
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

from mixfs_torch import kernels
from mixfs_torch.app import Job
from mixfs_torch.config import keys, overridden, runtime, scalar, validate
from mixfs_torch.experiments.control import job_kernels
from mixfs_torch.features import NGnet
from mixfs_torch.identity import code, fields, label
from mixfs_torch.logging import Writer, write_json
from mixfs_torch.models.base import DynamicsModel, Transition
from mixfs_torch.provenance import KEY as PROVENANCE
from mixfs_torch.provenance import Provenance
from mixfs_torch.provenance import table as provenance_table
from mixfs_torch.seeding import run_generators
from mixfs_torch.stats import bootstrap_ci

log = logging.getLogger(__name__)


def rms_error(model: DynamicsModel, x: torch.Tensor, phi: torch.Tensor,
              target: torch.Tensor) -> torch.Tensor:
    """``[R]``: root mean square over points and features of ``f_a(phi, x) - target``."""
    pred = model.predict(phi, x, 0)
    return (pred - target).square().mean(dim=(-2, -1)).sqrt()


def preflight(cfg: DictConfig, here: bool = True, made: dict | None = None) -> None:
    """What a job of ``cfg`` refuses before its first sample, refused now (``ConfigError``):
    every value's rule (``here=False``: the job's GPU is its own machine's to check) and the 1-D
    system's own checks. ``made``: the sweep's store (nothing here is worth keeping)."""
    validate(cfg, OmegaConf.get_type(cfg), here=here)
    with keys("env.system."):
        instantiate(cfg.env.system)


def train(cfg: DictConfig, output_dir: str | Path | None = None,
          job: Job | None = None) -> dict[str, Any]:
    """Train ``cfg.runs`` models at once and return the metrics (also ``output_dir``'s
    ``metrics.json`` and TensorBoard curves; ``job``, from the app, gives the folder and the
    overrides). Every value is checked first (``ConfigError`` before any work)."""
    if job is not None:
        output_dir = job.output_dir
    overrides = [] if job is None else list(job.overrides)
    validate(cfg)
    device, dtype = runtime(cfg)
    made = Provenance(device, (job or Job()).command)
    runs = cfg.runs
    n_samples = sorted(set(cfg.n_samples))
    with keys("env.system."):
        system = instantiate(cfg.env.system)
    features = NGnet.from_centres(OmegaConf.to_container(cfg.env.features.centres),
                                  cfg.env.features.sigma, runs=runs, dtype=dtype, device=device)
    with keys("model."):
        model: DynamicsModel = instantiate(cfg.model, features=features,
                                           n_actions=system.n_actions)
    compiled = job_kernels(cfg, device, dtype)
    kernels.attach(model, kernels=compiled)
    identity = model.identity()
    made.add_code(code(identity))
    name = label(identity)

    # every sample of every run up front: the loop below only learns
    generators = run_generators(cfg.seed, runs, cfg.first_run)
    xs = system.sample_states(generators, n_samples[-1], dtype=dtype, device=device)
    xs_next = system.step(xs)
    phis, phis_next = features(xs), features(xs_next)  # [R, N, K]
    grid = system.evaluation_grid(dtype=dtype, device=device).expand(runs, -1, -1)
    grid_phi, grid_target = features(grid), features(system.step(grid))

    writer = Writer(output_dir if output_dir is not None and cfg.tensorboard else None,
                    per_run=cfg.per_run_curves)
    writer.text(PROVENANCE, provenance_table(made.record))
    where = "" if output_dir is None else f", in {output_dir}"
    log.info("start: %s on %s, %d runs x %d samples (the RMS at %d values of N_smp1, %d to %d), "
             "overrides [%s]%s", name, system.settings().get("env", "line1d"), runs,
             n_samples[-1], len(n_samples), n_samples[0], n_samples[-1], " ".join(overrides),
             where)
    clock = time.perf_counter()
    zeros = torch.zeros(runs, dtype=torch.long, device=device)
    active = torch.ones(runs, dtype=torch.bool, device=device)
    no_reward = torch.zeros(runs, dtype=dtype, device=device)
    rms = []
    checkpoints = iter(n_samples)
    next_eval = next(checkpoints)
    for n in tqdm(range(n_samples[-1]), desc=f"{name} x{runs} runs", disable=None,
                  leave=False):
        model.update(Transition(x=xs[:, n], phi=phis[:, n], action=zeros, reward=no_reward,
                                x_next=xs_next[:, n], phi_next=phis_next[:, n], active=active))
        if n + 1 == next_eval:
            rms.append(rms_error(model, grid, grid_phi, grid_target))
            writer.runs("losses/model_rms", rms[-1], next_eval)
            next_eval = next(checkpoints, None)
    rms_runs = torch.stack(rms, dim=1).double().cpu()  # [R, len(n_samples)]
    lo, hi = bootstrap_ci(rms_runs.numpy())
    metrics = {
        **identity,
        # which path each part stepped on (mixfs_torch.kernels.twins)
        "kernels": {"features": "torch" if features.kernels is None else "compiled",
                    "model": "torch" if model.kernels is None else "compiled"},
        "task": system.settings(),
        "n_samples": n_samples,
        "rms_mean": rms_runs.mean(0).tolist(),
        "rms_ci95": [lo.tolist(), hi.tolist()],
        "rms_runs": rms_runs.tolist(),
        "overrides": overrides,
        "config": OmegaConf.to_container(cfg, resolve=True, enum_to_str=True),
        PROVENANCE: made.tick(),
    }
    log.info("end: %s: mean RMS %.4f  95%% CI [%.4f, %.4f] after %d samples (%.4f after %d) over "
             "%d runs; %d samples per run in %.1f s%s", name, metrics["rms_mean"][-1],
             metrics["rms_ci95"][0][-1], metrics["rms_ci95"][1][-1], n_samples[-1],
             metrics["rms_mean"][0], n_samples[0], runs, n_samples[-1],
             time.perf_counter() - clock, where)
    if output_dir is not None:
        writer.hparams({**_flat_hparams(cfg), **overridden(cfg, overrides), "model": name,
                        **{k: scalar(identity.get(k)) for k in fields("model")},
                        **{f"task.{k}": v for k, v in metrics["task"].items()}},
                       {"hparams/final_rms": metrics["rms_mean"][-1]})
        write_json(Path(output_dir) / "metrics.json", metrics)
    writer.close()
    return metrics


def summary(metrics: dict[str, Any], at: tuple[int, ...] = (10, 100, 2000)) -> str:
    """A few lines for the terminal: the mean RMS with its interval at a few N_smp1 (the nearest
    N evaluated) and the overrides."""
    n = metrics["n_samples"]
    lines = [f"{label(metrics)}: {len(metrics['rms_runs'])} runs, N_smp1 = {n[0]} to {n[-1]}"]
    for target in sorted({min(n, key=lambda v, t=t: abs(v - t)) for t in at}):
        i = n.index(target)
        lines.append(f"  RMS at N_smp1 = {target}: {metrics['rms_mean'][i]:.4f}  95% CI "
                     f"[{metrics['rms_ci95'][0][i]:.4f}, {metrics['rms_ci95'][1][i]:.4f}]")
    if metrics.get("overrides"):
        lines.append(f"  overrides: {' '.join(metrics['overrides'])}")
    return "\n".join(lines)


def _flat_hparams(cfg: DictConfig) -> dict[str, Any]:
    flat = {"model": cfg.model._target_.rsplit(".", 1)[-1], "runs": cfg.runs,
            "seed": cfg.seed, "alpha": cfg.alpha}
    for key in ("update_rule", "lambda_x", "constrain"):
        if key in cfg.model:
            flat[f"model.{key}"] = cfg.model[key]
    return flat
