"""Fig. 2: the RMS error of the predicted next feature vector against the number of samples.

Each run trains one model on-line on its own stream of samples ``x ~ U(-2.5, 2.5)`` and is
evaluated on the 251-point grid after its first ``N`` samples, for every ``N`` in
``cfg.n_samples`` (SPEC 2: a model evaluated after its first N samples of a stream *is* a run
with N samples).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from tqdm.auto import tqdm

from mixfs_torch import kernels
from mixfs_torch.analysis.style import label
from mixfs_torch.app import Job
from mixfs_torch.config import keys, overridden, runtime, validate
from mixfs_torch.experiments.control import job_kernels
from mixfs_torch.features import NGnet
from mixfs_torch.logging import Writer, write_json
from mixfs_torch.models.base import DynamicsModel, Transition
from mixfs_torch.seeding import run_generators
from mixfs_torch.stats import bootstrap_ci

log = logging.getLogger(__name__)


def rms_error(model: DynamicsModel, x: torch.Tensor, phi: torch.Tensor,
              target: torch.Tensor) -> torch.Tensor:
    """``[R]``: root mean square over points and features of ``f_a(phi, x) - target``."""
    pred = model.predict(phi, x, 0)
    return (pred - target).square().mean(dim=(-2, -1)).sqrt()


def train(cfg: DictConfig, output_dir: str | Path | None = None,
          job: Job | None = None) -> dict[str, Any]:
    """Train ``cfg.runs`` models at once and return the metrics (also written to
    ``output_dir/metrics.json`` with the TensorBoard curves, when ``output_dir`` is given).

    Every value is checked first (``ConfigError`` before any work). ``job`` (from the app) gives
    the folder and the overrides, which ``metrics.json`` records."""
    if job is not None:
        output_dir = job.output_dir
    overrides = [] if job is None else list(job.overrides)
    validate(cfg)
    device, dtype = runtime(cfg)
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
        "task": system.settings(),
        "n_samples": n_samples,
        "rms_mean": rms_runs.mean(0).tolist(),
        "rms_ci95": [lo.tolist(), hi.tolist()],
        "rms_runs": rms_runs.tolist(),
        "overrides": overrides,
        "config": OmegaConf.to_container(cfg, resolve=True, enum_to_str=True),
    }
    log.info("%s: mean RMS %.4g after %d samples, %.4g after %d", name,
             metrics["rms_mean"][0], n_samples[0], metrics["rms_mean"][-1], n_samples[-1])
    if output_dir is not None:
        writer.hparams({**_flat_hparams(cfg), **overridden(cfg, overrides),
                        "model": name, **{f"task.{k}": v for k, v in metrics["task"].items()}},
                       {"hparams/final_rms": metrics["rms_mean"][-1]})
        write_json(Path(output_dir) / "metrics.json", metrics)
    writer.close()
    return metrics


def _flat_hparams(cfg: DictConfig) -> dict[str, Any]:
    flat = {"model": cfg.model._target_.rsplit(".", 1)[-1], "runs": cfg.runs,
            "seed": cfg.seed, "alpha": cfg.alpha}
    for key in ("update_rule", "lambda_x", "constrain"):
        if key in cfg.model:
            flat[f"model.{key}"] = cfg.model[key]
    return flat
