"""Checks every config value before any work starts, and the helpers the apps share.

Importing it does not import torch (the checks that need it import it when they run), so the
process that composes a sweep's configs and launches its jobs starts fast.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from omegaconf import DictConfig, ListConfig, OmegaConf

if TYPE_CHECKING:
    import torch


class ConfigError(ValueError):
    """A config value that is not allowed; the message names the key, the value and the rule."""


def _range(start: int, stop: int, step: int = 1) -> list[int]:
    """``${mixfs.range:10,2000,10}`` -> ``[10, 20, ..., 2000]`` (``stop`` included)."""
    return list(range(int(start), int(stop) + 1, int(step)))


if not OmegaConf.has_resolver("mixfs.range"):
    OmegaConf.register_new_resolver("mixfs.range", _range)


def require(cfg: DictConfig, key: str, ok: Callable[[Any], bool], allowed: str) -> Any:
    """The value at ``key``, or a ``ConfigError`` naming it when ``ok(value)`` is false."""
    value = OmegaConf.select(cfg, key, throw_on_missing=True)
    try:
        good = ok(value)
    except (TypeError, ValueError):
        good = False
    if not good:
        shown = OmegaConf.to_container(value) if isinstance(value, (DictConfig, ListConfig)) \
            else value
        raise ConfigError(f"config key '{key}' = {shown!r} is not allowed: {allowed}")
    return value


def is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


DTYPES = ("float32", "float64")  # the names of torch's dtypes a config may ask for


def check_device(cfg: DictConfig, key: str = "device") -> torch.device:
    """``cpu``, ``cuda`` or ``cuda:N``; cuda only where torch sees a GPU."""
    import torch

    def ok(v: Any) -> bool:
        dev = torch.device(v)
        if dev.type == "cuda":
            return torch.cuda.is_available() and (dev.index or 0) < torch.cuda.device_count()
        return dev.type == "cpu"

    return torch.device(require(cfg, key, ok, "cpu, or cuda / cuda:N where a GPU is visible"))


def check_common(cfg: DictConfig) -> tuple[torch.device, torch.dtype]:
    """The keys every app has: runs, seed, first_run, alpha, device, dtype, threads.

    Sets torch's intra-op threads to ``threads``: the tensors here are small, so more threads
    only cost, and parallel jobs on one machine must not oversubscribe its cores.
    """
    import torch

    require(cfg, "runs", lambda v: is_int(v) and v >= 1, "an integer >= 1")
    require(cfg, "seed", lambda v: is_int(v) and v >= 0, "an integer >= 0")
    require(cfg, "first_run", lambda v: is_int(v) and v >= 0, "an integer >= 0")
    require(cfg, "alpha", lambda v: is_number(v) and v > 0, "a number > 0")
    dtype = getattr(torch, require(cfg, "dtype", lambda v: v in DTYPES, " or ".join(DTYPES)))
    threads = require(cfg, "threads", lambda v: v is None or (is_int(v) and v >= 1),
                      "null or an integer >= 1")
    device = check_device(cfg)
    if threads is not None:
        torch.set_num_threads(threads)
    return device, dtype


def check_model(cfg: DictConfig) -> None:
    require(cfg, "model._target_", lambda v: isinstance(v, str) and v.startswith("mixfs_torch."),
            "a model class of mixfs_torch.models (choose model=simple|mixfs|mixfs_autograd)")
    if OmegaConf.select(cfg, "model.update_rule") is not None:
        require(cfg, "model.update_rule", lambda v: v in ("two_step", "autograd"),
                "two_step or autograd")
    if OmegaConf.select(cfg, "model.lambda_x") is not None:
        require(cfg, "model.lambda_x", lambda v: is_number(v) and v >= 0, "a number >= 0")
